"""Atomic file writes: a temporary file beside the target, flushed to disk, renamed over it. A crash
or an exception leaves the old file (or none), never a half-written one; temporaries are named
``.tmp-<name>-<pid>-...`` so a sweep's cleanup recognises leftovers of killed runs. Files that land
together (a sample, a report) are written into a :func:`staging_dir` and renamed into place."""
from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


#: what open() would give a new file (mkstemp makes it 0600, unreadable for other Dask workers' users)
FILE_MODE = 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path to write ``path``'s content to; on success it replaces ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp-{path.name}-{os.getpid()}-", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write(path: str | Path, data: bytes) -> Path:
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return Path(path)


@contextlib.contextmanager
def staging_dir(parent: str | Path, name: str):
    """Yield a fresh ``.staging-<name>-...`` folder in ``parent`` (the same file system as the targets,
    so ``os.replace`` moves its files into place atomically); removed afterwards, whatever happens."""
    stage = Path(tempfile.mkdtemp(prefix=f".staging-{name}-", dir=parent))
    try:
        yield stage
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def file_sha256(path: Path) -> str:
    """sha256 of a file's contents, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
