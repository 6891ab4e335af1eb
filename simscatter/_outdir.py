"""An output folder as every writing command (render, sweep, pretrain, evaluate, validate) uses it.

- :class:`Lock`: ``<out>/.simscatter/lock``, an ``fcntl.flock`` (exclusive, non-blocking) held while
  the command writes; the kernel releases it when the process dies (kill -9 included), so a stale
  lock never blocks. A second writer into the same folder is refused (exit 2) and names the holder.
- :func:`remove_leftovers`: temporaries of killed runs (``.tmp-`` files of :mod:`._atomic`,
  ``.staging-`` and ``.old-`` folders, ``.probe-`` files) in the folder and the two levels below it,
  which holds every place a command writes to (``MuS-Polar3D_*/``, ``MuS-Polar3D_Raw/<Object>_<view>/``,
  ``.simscatter/``, ``heatmaps/``).
- :func:`writing`: create and probe the folder, take the lock, remove leftovers; if the command
  fails before writing anything, remove what it created, so bad input leaves no empty folder.
"""
from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
from pathlib import Path

from .config import SpecError

STATE_DIR = ".simscatter"
LEFTOVER_PREFIXES = (".staging-", ".old-", ".tmp-", ".probe-")


def check_writable(out_dir: Path) -> None:
    """Create ``out_dir`` and prove a file can be written there (before any rendering)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SpecError(f"--out {out_dir} exists and is not a folder")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.NamedTemporaryFile(dir=out_dir, prefix=".probe-"):
        pass


class Lock:
    def __init__(self, out: Path):
        self.path = Path(out) / STATE_DIR / "lock"
        self.fd = None

    def acquire(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            finally:
                os.close(fd)
            raise SpecError(f"{self.path.parent.parent}: another simscatter run (pid {holder}) is writing "
                            "this output folder; wait for it or use another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing drops the flock
            self.fd = None

    def __enter__(self):
        self.acquire()
        return self

    def __exit__(self, *exc):
        self.release()


def remove_leftovers(out: Path) -> list[Path]:
    """Temporaries of runs that died, in ``out`` and two levels below (only called holding the lock)."""
    gone = []
    out = Path(out)

    def scan(folder: Path, depth: int) -> None:
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except (FileNotFoundError, NotADirectoryError):
            return
        for e in entries:
            p = Path(e.path)
            if e.name.startswith(LEFTOVER_PREFIXES):
                shutil.rmtree(p) if e.is_dir(follow_symlinks=False) else p.unlink()
                gone.append(p)
            elif depth < 2 and e.is_dir(follow_symlinks=False):
                scan(p, depth + 1)
    scan(out, 0)
    return gone


def refuse_other_kind(out: Path, kind: str) -> None:
    """One folder, one kind of output: a sweep (or pretraining set) owns its folder with its manifest
    (``.simscatter/plan.json``); ``render`` writes loose samples. ``kind``: the writer, "render" or
    "sweep"; the other kind's folder is refused (call it holding the lock)."""
    out = Path(out)
    if kind == "render":
        if (out / STATE_DIR / "plan.json").is_file():
            raise SpecError(f"--out {out} holds a sweep (its manifest.csv lists the samples); render into "
                            "another folder, or rerun the sweep's command to finish it")
        return
    if (out / STATE_DIR / "plan.json").is_file():
        return
    import json
    for mat in sorted((out / "MuS-Polar3D_Mat").glob("*.mat")):
        try:
            side = json.loads(mat.with_suffix(".json").read_text())
        except (OSError, ValueError):
            side = None
        if not (isinstance(side, dict) and "sweep" in side):
            raise SpecError(f"--out {out} holds samples a sweep did not make ({mat.stem}, ...); sweep into a "
                            "new folder (one folder, one manifest)")


def _only_state(out: Path) -> bool:
    """Nothing in ``out`` but the state folder holding its lock (a command that wrote nothing)."""
    names = {p.name for p in out.iterdir()}
    return names <= {STATE_DIR} and all(p.name == "lock" for p in (out / STATE_DIR).glob("*"))


@contextlib.contextmanager
def writing(out: str | Path):
    """Hold ``out`` for writing: created and probed, locked, cleared of leftovers. On an error before
    anything was written, the folder (if this call created it) or its state folder is removed again."""
    out = Path(out)
    existed, state_existed = out.is_dir(), (out / STATE_DIR).is_dir()
    check_writable(out)
    lock = Lock(out)
    lock.acquire()  # refused: the holder's folder, left alone
    try:
        remove_leftovers(out)
        yield out
    except BaseException:
        if _only_state(out):
            if not existed:
                shutil.rmtree(out, ignore_errors=True)
            elif not state_existed:
                shutil.rmtree(out / STATE_DIR, ignore_errors=True)
        raise
    finally:
        lock.release()
