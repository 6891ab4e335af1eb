"""A sweep's state in ``<out>/.simscatter/``: the lock (:mod:`.._outdir`), the plan fingerprint and
the journal.

- ``plan.json``: the plan's fingerprint (options, jobs, seeds, and the sha256 of every input file's
  contents: :meth:`.plan.Plan.inputs`); a rerun with other options or edited inputs into the same
  folder is refused, naming the changed files, instead of mixing two datasets; only the finished
  samples' jobs must match (the inputs of samples that never finished may change). Written just before
  the first sample lands, so a run that fails to start leaves the folder open to other inputs.
- ``journal.jsonl``: one JSON line per finished sample (name, status, sha256 of each file, seconds,
  error), appended and fsynced only after the sample's files are in place. A line cut short by a
  kill is ignored. On resume a sample counts as done only if its files still hash to the journal's
  digests; everything else is rendered again.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from .._atomic import atomic_write, file_sha256
from .._outdir import STATE_DIR
from ..config import SpecError


def check_plan(out: Path, plan, finished: set[str]) -> bool:
    """Refuse a folder whose finished samples another plan made; name the input files that changed.

    Only finished samples (``finished``: names whose files verify against the journal) must match:
    each must be in ``plan`` with its job's fingerprint (:meth:`.plan.Plan.job_fingerprints`)
    unchanged, so a rerun may change the inputs of samples that never finished (a mesh fixed after
    its samples failed). Returns True when ``plan.json`` is another plan's and must be rewritten."""
    p = out / STATE_DIR / "plan.json"
    if not p.exists():
        return False
    try:
        old = json.loads(p.read_text())
    except (ValueError, OSError):
        old = {}
    if isinstance(old, dict) and old.get("fingerprint") == plan.fingerprint():
        return False
    old_jobs = old.get("jobs") if isinstance(old, dict) and isinstance(old.get("jobs"), dict) else None
    if not finished:
        return True
    if old_jobs is not None:
        new_jobs, job_of = plan.job_fingerprints(), plan.job_of()
        stray = sorted(n for n in finished if n not in job_of)
        if stray:
            raise SpecError(f"{out} holds finished samples this command would not make ({', '.join(stray[:3])}"
                            + (", ..." if len(stray) > 3 else "") + "); use a new --out, or remove the folder "
                            "to start over")
        if all(old_jobs.get(job_of[n]) == new_jobs[job_of[n]] for n in finished):
            return True
    old_inputs = old.get("inputs", {}) if isinstance(old, dict) and isinstance(old.get("inputs"), dict) else {}
    inputs = plan.inputs
    changed = sorted(k for k in set(old_inputs) | set(inputs) if old_inputs.get(k) != inputs.get(k))
    raise SpecError(f"{out} holds a sweep with other inputs ("
                    + (f"changed: {', '.join(changed)}" if changed and old_inputs else
                       "scene, objects, doses, size, spp or seed differ")
                    + "); use a new --out, or remove the folder to start over")


def write_plan(out: Path, plan, summary: dict) -> None:
    """Record the plan (just before the first sample's record: a run that fails to start leaves none)."""
    atomic_write(out / STATE_DIR / "plan.json",
                 (json.dumps({"fingerprint": plan.fingerprint(), "inputs": plan.inputs,
                              "jobs": plan.job_fingerprints(), **summary}, indent=2, sort_keys=True,
                             default=str) + "\n").encode())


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


def touched(out: Path, rec: dict | None) -> bool:
    """A finished sample's record whose files are (some of them) still there but no longer verify:
    edited after the sweep wrote them (call it for records that :func:`verified` refused)."""
    return bool(rec and rec.get("status") == "ok" and rec.get("files")
                and any((out / rel).is_file() for rel in rec["files"]))
