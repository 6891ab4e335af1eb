"""Run a plan into an output folder: lock, resume, execute, then the dataset-level files.

Resume = skip the samples whose journal record is ok and whose files still hash as recorded; a job
(object, view) with any sample left is run again for those samples only (its clean capture is
rendered again in memory when needed, with the same seed, hence the same bytes).
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .._outdir import refuse_other_kind, remove_leftovers, writing
from . import layout
from .plan import Plan
from .state import Journal, check_plan, touched, verified, write_plan
from .worker import NO_SPACE, bytes_bound, free_bytes


class Progress:
    """A bar with ETA on a terminal (one line, redrawn), plain lines otherwise (at most every
    ``every_s`` seconds, and at the end)."""

    def __init__(self, total: int, done: int, stream=None, every_s: float = 10.0):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.total, self.done, self.start_done = total, done, done
        self.failed = 0
        self.t0 = self.last = time.monotonic()
        self.every_s = every_s

    def _eta(self) -> str:
        new = self.done - self.start_done
        if new <= 0:
            return "--"
        s = (time.monotonic() - self.t0) / new * (self.total - self.done)
        return f"{int(s // 3600)}:{int(s % 3600 // 60):02d}:{int(s % 60):02d}"

    def update(self, rec: dict) -> None:
        self.done += 1
        self.failed += rec.get("status") != "ok"
        now = time.monotonic()
        if self.tty:
            w = 30
            fill = int(w * self.done / max(self.total, 1))
            self.stream.write(f"\r[{'#' * fill}{'.' * (w - fill)}] {self.done}/{self.total} samples, "
                              f"{self.failed} failed, ETA {self._eta()} ")
            if self.done == self.total:
                self.stream.write("\n")
            self.stream.flush()
        elif now - self.last >= self.every_s or self.done == self.total:
            self.last = now
            self.stream.write(f"simscatter: {self.done}/{self.total} samples ({self.failed} failed), "
                              f"elapsed {now - self.t0:.0f} s, ETA {self._eta()}, last {rec['name']}\n")
            self.stream.flush()


@dataclass
class Summary:
    total: int
    ok: int
    failed: int
    resumed: int          # samples found finished and verified
    attempted: int        # samples rendered (or failed) by this run
    seconds: float
    counts: dict
    no_space: int = 0     # failed samples that did not fit on the output's disk


def _no_space(rec: dict) -> bool:
    """A failed sample that the disk could not hold: not rendered (:func:`worker.check_space`) or its
    write ran out of space (ENOSPC)."""
    err = rec.get("error", "")
    return rec.get("status") != "ok" and (NO_SPACE in err or "No space left on device" in err)


def space_line(out: Path, need_bytes: int) -> str:
    """The free space of ``out``'s file system beside what a run writes at most (and what happens
    when it does not fit)."""
    free = free_bytes(out)
    if free is None:
        return "the output's file system does not say how much space it has free"
    line = f"{free / 1e9:.3g} GB free in {out}"
    if free < need_bytes:
        line += (f", less than the {need_bytes / 1e9:.3g} GB all the files may take: an object-view that does not "
                 "fit is not rendered and its samples fail saying so (free space and rerun to finish)")
    return line


def _base_object(job) -> str:
    return json.loads(job.extra).get("base_object", job.object)


def run_plan(plan: Plan, out_dir: str | Path, executor, command: str = "", progress: bool = True,
             stream=None) -> Summary:
    t0 = time.perf_counter()
    out = Path(out_dir)
    with writing(out):
        refuse_other_kind(out, "sweep")
        journal = Journal(out)
        previous = journal.read()
        finished = {n for n, r in previous.items() if verified(out, r)}
        job_names = [s.name for s in plan.samples()]
        replan = check_plan(out, plan, finished)
        records = {s.name: previous[s.name] for s in plan.samples() if s.name in finished}
        resumed = len(records)
        changed = sorted(n for n in job_names if n not in finished and touched(out, previous.get(n)))
        if changed and progress:
            (stream or sys.stderr).write(
                f"simscatter: {len(changed)} finished samples' files changed since this sweep wrote them "
                f"({', '.join(changed[:3])}{', ...' if len(changed) > 3 else ''}): rendering them again "
                "replaces those files\n")
        tasks = []
        for job in sorted(plan.jobs, key=lambda j: j.key):
            skip = frozenset(s.name for s in job.samples if s.name in records)
            if len(skip) < len(job.samples):
                tasks.append((job, skip))
        bar = Progress(len(plan.samples()), resumed, stream) if progress else None
        if tasks and progress:  # what lands; the bar's ETA is measured as samples finish
            from ..writers.mus_polar3d import size_line
            spec = tasks[0][0].spec()
            todo = sum(len(j.samples) - len(skip) for j, skip in tasks)
            w, h = tasks[0][0].crop or (spec.width_px, spec.height_px)
            need = sum(bytes_bound(j, spec, len(j.samples) - len(skip)) for j, skip in tasks)
            bar.stream.write(f"simscatter: {size_line(todo, w, h, spec.render.spp)}; {space_line(out, need)}\n")
            bar.stream.flush()

        def record_plan():
            write_plan(out, plan, {"mode": plan.mode, "seed": plan.global_seed, "samples": len(plan.samples())})

        if replan:  # the finished samples match this plan: it replaces the recorded one
            record_plan()

        def on_records(recs):
            if not journal.path.exists():
                record_plan()  # before the first record: a run that fails to start leaves no plan
            for rec in recs:
                journal.append(rec)  # after the sample's files are in place (the worker wrote them)
                records[rec["name"]] = rec
                if bar:
                    bar.update(rec)

        if tasks:
            executor.run(tasks, out, on_records)
            remove_leftovers(out)  # staging folders of workers that died mid-sample (their jobs were redone)
        if not journal.path.exists():
            record_plan()
        ok = {n for n, r in records.items() if r.get("status") == "ok"}
        ok_objects = {_base_object(j) for j in plan.jobs if any(s.name in ok for s in j.samples)}
        layout.write_meshes(out, plan, {o.name for o in plan.objects} - ok_objects)
        counts = layout.write_split_lists(out, plan, ok)
        layout.write_manifest(out, plan, records)
        layout.write_readme(out, plan, records, counts, command)
    n = len(plan.samples())
    return Summary(n, len(ok), n - len(ok), resumed, len(records) - resumed, time.perf_counter() - t0, counts,
                   sum(_no_space(r) for r in records.values()))
