"""Run one job (object, view) on whatever process holds it: clean capture and ground truth once,
then every dose, each sample written atomically (``write_sample``) before its record is returned."""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

from ..separation import add_separation
from ..simulate import set_threads
from .plan import Job
from .state import file_sha256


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


def run_job(job: Job, out_dir: str, skip=(), threads: int | None = None, on_sample=None) -> list[dict]:
    """Render ``job``'s samples not in ``skip`` into ``out_dir``; returns one record per sample
    (``on_sample(record)`` is called as each lands). Errors are records, never exceptions: a broken
    mesh fails this job's samples, not the sweep."""
    import numpy as np

    from ..capture import capture, capture_series, passes
    from ..materials import load_material
    from ..writers.mus_polar3d import write_sample

    out = Path(out_dir)
    skip = set(skip)
    todo = [s for s in job.samples if s.name not in skip]
    records = []

    def emit(rec):
        records.append(rec)
        if on_sample is not None:
            on_sample(rec)

    if not todo:
        return records
    t0 = time.perf_counter()
    try:
        set_threads(threads)
        spec = job.spec()
        mat = load_material(job.material)
        if job.material_params:
            mat = dataclasses.replace(mat, **dict(job.material_params))
        extra = json.loads(job.extra)
        clean_s = job.samples[0]
        placement = None
        if job.crop:   # one window for the object-view: its clean reference and every dose
            from ..simulate import Shot
            from ..simulate.crop import place_window
            win = place_window(Shot(spec, mat, job.view), job.crop, clean_s.seed, job.key)
            spec = spec.with_overrides({"render.crop_px": win.crop_px})
            placement = win.to_dict()
        ref, _ = capture(spec, mat, job.view, 0.0, k=0, seed=clean_s.seed, label=job.object,
                         crop_placement=placement)
        if ref.name != clean_s.name:
            raise RuntimeError(f"capture named the sample {ref.name}, the plan says {clean_s.name}")
    except Exception as exc:  # the whole job fails: no clean reference, no ground truth
        err = _error(exc)
        for s in todo:
            emit(_record(s, "failed", time.perf_counter() - t0, error=err))
        return records
    ref.metadata["sweep"] = dict(extra, seed=clean_s.seed)
    if clean_s.name not in skip:
        try:
            if job.separate:
                add_separation(ref, spec, mat, job.view)
            files = digest_files(out, write_sample(out, ref, exr=job.exr))
            emit(_record(clean_s, "ok", time.perf_counter() - t0, files))
        except Exception as exc:
            emit(_record(clean_s, "failed", time.perf_counter() - t0, error=_error(exc)))
    by_dose = {s.dose_ml: s for s in job.samples[1:]}
    try:
        groups = passes(spec, list(by_dose), job.doses_per_pass)
    except Exception as exc:
        groups, err = [], _error(exc)
        for s in job.samples[1:]:
            if s.name not in skip:
                emit(_record(s, "failed", time.perf_counter() - t0, error=err))
    for group in groups:
        members = [by_dose[d] for d in group]
        if all(s.name in skip for s in members):
            continue   # a pass renders whole (its bytes depend on its doses), and lands only what is missing
        t1 = time.perf_counter()
        try:
            caps, _ = capture_series(spec, mat, job.view, group, ks=[s.k for s in members], seed=members[0].seed,
                                     label=job.object, reference=ref, crop_placement=placement)
        except Exception as exc:
            err = _error(exc)
            for s in members:
                if s.name not in skip:
                    emit(_record(s, "failed", time.perf_counter() - t1, error=err))
            continue
        for s, cap in zip(members, caps):
            if s.name in skip:
                continue
            try:
                if cap.name != s.name:
                    raise RuntimeError(f"capture named the sample {cap.name}, the plan says {s.name}")
                cap.metadata["sweep"] = dict(extra, seed=members[0].seed)
                if not all(np.isfinite(a).all() for a in (cap.images, cap.clean_images)):
                    raise ValueError("non-finite image values")
                if job.separate:
                    add_separation(cap, spec, mat, job.view)
                written = write_sample(out, cap, exr=job.exr)
                if job.truth:  # the oracle's t, t_object and B: three more renders (simulate/truth.py)
                    from ..writers.truth import write_truth
                    from ..simulate.truth import compute_truth
                    maps = compute_truth(spec, mat, job.view, s.dose_ml, seed=s.seed, spp=cap.metadata["spp"],
                                         gain=cap.metadata["sensor"]["gain_per_radiance"])
                    written.append(write_truth(out, s.name, maps))
                files = digest_files(out, written)
                emit(_record(s, "ok", (time.perf_counter() - t1) / len(members), files))
            except Exception as exc:
                emit(_record(s, "failed", time.perf_counter() - t1, error=_error(exc)))
    return records
