"""Run one job (object, view) on whatever process holds it: clean capture and ground truth once,
then every dose, each sample written atomically (``write_sample``) on a writer thread while the next
renders, its record returned once its files are in place."""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..simulate import set_threads
from ..writers import sidecar
from .plan import Job
from .._atomic import file_sha256


def digest_files(out: Path, paths) -> dict:
    """{path relative to ``out``: sha256} for the files (folders expanded, sorted)."""
    files = []
    for p in paths:
        p = Path(p)
        files += sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
    return {q.relative_to(out).as_posix(): file_sha256(q) for q in sorted(files)}


def _record(s, status: str, seconds: float, files=None, error: str = "") -> dict:
    return {"name": s.name, "status": status, "files": files or {}, "seconds": round(seconds, 3),
            "error": error, "pid": os.getpid(), "host": os.uname().nodename}


def _error(exc: BaseException) -> str:
    msg = f"{type(exc).__name__}: {exc}".replace("\n", " ").strip()
    return msg[:500]


#: samples of a job handed to its writer thread and not yet written
WRITES_IN_FLIGHT = 1
#: how a sample that was not rendered for want of disk space says so (its record's error)
NO_SPACE = "not enough free space"


class NoSpace(OSError):
    """The output's file system cannot hold a job's samples: they are not rendered."""


def bytes_bound(job: Job, spec, n_samples: int) -> int:
    """What ``n_samples`` samples of ``job`` (scene ``spec``) write at most [bytes]
    (:func:`simscatter.writers.mus_polar3d.sample_bytes_bound`)."""
    from ..writers.mus_polar3d import sample_bytes_bound
    w, h = job.crop or (spec.width_px, spec.height_px)
    return n_samples * sample_bytes_bound(w, h, mosaic=spec.camera.mosaic != "off", exr=job.exr,
                                          truth=job.truth, separate=job.separate)


def free_bytes(out: Path) -> int | None:
    """The free space of ``out``'s file system [bytes]; None where it does not say."""
    try:
        return shutil.disk_usage(out).free
    except OSError:
        return None


def check_space(out: Path, job: Job, spec, n_samples: int) -> None:
    """Raise :class:`NoSpace` unless the file system of ``out`` has room for ``n_samples`` samples
    of ``job`` at their upper bound (:func:`bytes_bound`): a sweep that fills its disk overnight
    fails the rest in seconds instead of rendering each for minutes and failing its write. A file
    system that does not report its free space is trusted."""
    need = bytes_bound(job, spec, n_samples)
    free = free_bytes(out)
    if free is not None and free < need:
        raise NoSpace(f"{NO_SPACE} in {out}: {free / 1e6:.0f} MB free, this object-view's {n_samples} samples "
                      f"need up to {need / 1e6:.0f} MB; not rendered (free space and rerun the same command to resume)")


def run_job(job: Job, out_dir: str, skip=(), threads: int | None = None, on_sample=None) -> list[dict]:
    """Render ``job``'s samples not in ``skip`` into ``out_dir``; returns one record per sample
    (``on_sample(record)`` is called as each lands). Errors are records, never exceptions: a broken
    mesh fails this job's samples, not the sweep."""
    import numpy as np

    from ..materials import load_material
    from ..object_view import Dose, render_object_view
    from ..writers.mus_polar3d import write_sample
    from ..writers.truth import write_truth

    out = Path(out_dir)
    skip = set(skip)
    by_k = {s.k: s for s in job.samples}
    records = []

    lock = threading.Lock()
    failures = []

    def emit(rec):   # from the writer thread as each sample lands, or from this one
        with lock:
            records.append(rec)
            if on_sample is not None:
                on_sample(rec)

    if all(s.name in skip for s in job.samples):
        return records
    t0 = time.perf_counter()
    done = set()

    def write(s, item, since: float) -> dict:
        try:
            cap = item.capture
            if cap.name != s.name:
                raise RuntimeError(f"capture named the sample {cap.name}, the plan says {s.name}")
            sidecar.add(cap.metadata, "sweep", dict(extra, seed=s.seed))
            if not all(np.isfinite(a).all() for a in (cap.images, cap.clean_images)):
                raise ValueError("non-finite image values")
            written = write_sample(out, cap, exr=job.exr)
            if item.truth is not None:
                written.append(write_truth(out, s.name, item.truth))
            return _record(s, "ok", time.perf_counter() - since, digest_files(out, written))
        except Exception as exc:
            return _record(s, "failed", time.perf_counter() - since, error=_error(exc))

    # Each sample is written on a thread while the next one is made (the renderer's and the
    # denoiser's threads leave a core idle in the writer's deflate, PNG and hashing work). Every record
    # goes through that one thread, so records are emitted (journaled) in render order, each as soon
    # as its sample's files are in place. At most WRITES_IN_FLIGHT samples are with the writer (the
    # memory bound: one being written while the next is made).
    slots = threading.BoundedSemaphore(WRITES_IN_FLIGHT)
    with ThreadPoolExecutor(1, thread_name_prefix="simscatter-write") as writer:
        def then_emit(fn, *args):
            def done(f):
                slots.release()
                try:
                    emit(f.result())
                except BaseException as exc:  # noqa: BLE001 - the journal failed: raised below, in this job
                    failures.append(exc)
            slots.acquire()
            writer.submit(fn, *args).add_done_callback(done)

        try:
            spec = job.spec()
            check_space(out, job, spec, sum(s.name not in skip for s in job.samples))
            set_threads(threads)
            mat = load_material(job.material)
            if job.material_params:
                mat = dataclasses.replace(mat, **dict(job.material_params))
            extra = json.loads(job.extra)
            clean_s = job.samples[0]
            view = render_object_view(spec, mat, job.view, label=job.object, clean_seed=clean_s.seed,
                                      doses=[Dose(s.k, s.dose_ml, s.seed) for s in job.samples[1:]],
                                      doses_per_pass=job.doses_per_pass, crop=job.crop, separate=job.separate,
                                      truth=job.truth, skip={s.k for s in job.samples if s.name in skip})
            for item in view:   # seconds: from the previous sample's being ready to this one's files landing
                s = by_k[item.k]
                done.add(s.name)
                since, t0 = t0, time.perf_counter()
                if item.error is not None:
                    then_emit(_record, s, "failed", t0 - since, None, _error(item.error))
                else:
                    then_emit(write, s, item, since)
        except Exception as exc:  # the whole job fails: no window, no clean reference, no ground truth
            err = _error(exc)
            for s in job.samples:
                if s.name not in skip and s.name not in done:
                    then_emit(_record, s, "failed", time.perf_counter() - t0, None, err)
    if failures:
        raise failures[0]
    return records
