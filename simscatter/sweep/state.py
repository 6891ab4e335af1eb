"""A sweep's state in ``<out>/.simscatter/``: the lock, the plan fingerprint and the journal.

- ``lock``: ``fcntl.flock`` (exclusive, non-blocking) held for the whole run; the kernel releases it
  when the process dies (kill -9 included), so a stale lock never blocks. A second run on the same
  folder is refused (exit 2) and names the holder's pid.
- ``plan.json``: the plan's fingerprint; a rerun with other options into the same folder is refused
  instead of mixing two datasets.
- ``journal.jsonl``: one JSON line per finished sample (name, status, sha256 of each file, seconds,
  error), appended and fsynced only after the sample's files are in place. A line cut short by a
  kill is ignored. On resume a sample counts as done only if its files still hash to the journal's
  digests; everything else is rendered again.
"""
from __future__ import annotations

import fcntl
import json
import os
import shutil
from pathlib import Path

from .._atomic import atomic_write
from ..config import SpecError
from ..writers.mus_polar3d import POL_DIR
from .worker import file_sha256

STATE_DIR = ".simscatter"


class Lock:
    def __init__(self, out: Path):
        self.path = out / STATE_DIR / "lock"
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


def check_plan(out: Path, fingerprint: str, summary: dict) -> None:
    """Record the plan's fingerprint, or refuse a folder that holds another plan's samples."""
    p = out / STATE_DIR / "plan.json"
    if p.exists():
        try:
            old = json.loads(p.read_text()).get("fingerprint")
        except (ValueError, OSError):
            old = None
        if old != fingerprint:
            raise SpecError(f"{out} holds a sweep with other inputs (scene, objects, doses, size, spp or seed "
                            "differ); use a new --out, or remove the folder to start over")
        return
    atomic_write(p, (json.dumps({"fingerprint": fingerprint, **summary}, indent=2, sort_keys=True, default=str)
                     + "\n").encode())


def remove_leftovers(out: Path) -> list[Path]:
    """Staging folders and replaced folders of runs that died (only called while holding the lock)."""
    gone = []
    for folder in (out, out / POL_DIR, out / STATE_DIR):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if p.name.startswith((".staging-", ".old-", ".tmp-")):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
                gone.append(p)
    return gone


class Journal:
    def __init__(self, out: Path):
        self.path = out / STATE_DIR / "journal.jsonl"

    def read(self) -> dict[str, dict]:
        """The last record per sample name; lines cut short by a kill are skipped."""
        last = {}
        if not self.path.exists():
            return last
        for line in self.path.read_bytes().split(b"\n"):
            try:
                rec = json.loads(line)
            except ValueError:
                continue
            if isinstance(rec, dict) and "name" in rec:
                last[rec["name"]] = rec
        return last

    def append(self, rec: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        line = (json.dumps(rec, sort_keys=True, allow_nan=False) + "\n").encode()
        fd = os.open(self.path, os.O_RDWR | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            # a kill can have cut the previous line short: start on a fresh line so this one parses
            size = os.fstat(fd).st_size
            if size and os.pread(fd, 1, size - 1) != b"\n":
                line = b"\n" + line
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


def verified(out: Path, rec: dict | None) -> bool:
    """A journal record whose sample is finished: status ok and every file hashes as recorded."""
    if not rec or rec.get("status") != "ok" or not rec.get("files"):
        return False
    for rel, digest in rec["files"].items():
        p = out / rel
        if not p.is_file() or file_sha256(p) != digest:
            return False
    return True
