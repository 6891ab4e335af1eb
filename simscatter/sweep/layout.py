"""The dataset-level files of a sweep: ``MuS-Polar3D_3D/``, the split lists, the manifest and the
dataset README. All are written atomically and depend only on the plan and the samples' bytes, so an
interrupted and resumed run ends with the same files as an uninterrupted one. Only ``timings.csv``
(seconds per sample) and ``.simscatter/`` (lock, journal) differ between runs."""
from __future__ import annotations

import csv
import hashlib
import io
import json
from pathlib import Path

import numpy as np

from .. import __version__
from .plan import SPLITS, Plan
from .._atomic import file_sha256
from .state import Journal
from .._atomic import atomic_write
from ..writers.naming import all_real

MESH_DIR = "MuS-Polar3D_3D"
SPLIT_FILE = "{}_list_withoutcleanwater.csv"


def obj_bytes(vertices: np.ndarray, faces: np.ndarray, name: str) -> bytes:
    """A plain Wavefront OBJ (positions and triangles, 1-based), fixed formatting: same mesh, same bytes."""
    buf = io.StringIO()
    buf.write(f"# {name}: normalised by simscatter (bounding box centred at the origin, largest extent = "
              f"scene object.size_m), metres, +y up, +z towards the camera in the front view\n")
    for x, y, z in np.asarray(vertices, np.float64):
        buf.write(f"v {x:.9g} {y:.9g} {z:.9g}\n")
    for a, b, c in np.asarray(faces, np.int64) + 1:
        buf.write(f"f {a} {b} {c}\n")
    return buf.getvalue().encode()


def write_meshes(out: Path, plan: Plan, failed_objects: set[str]) -> dict[str, str]:
    """``MuS-Polar3D_3D/<Object>.obj`` for each base object whose samples rendered: the mesh as
    used, normalised to the scene's size. Returns {object: error} for meshes that could not be read."""
    from ..config import load_scene
    from ..shapes import normalise, resolve
    errors = {}
    spec = load_scene(plan.jobs[0].scene_path).with_overrides(plan.description.get("overrides", {})) if plan.jobs else None
    for obj in plan.objects:
        if obj.name in failed_objects:
            continue
        try:
            mesh, _ = resolve(obj.shape)
            m = normalise(mesh, spec.object.size_m)
        except Exception as exc:
            errors[obj.name] = f"{type(exc).__name__}: {exc}"
            continue
        atomic_write(out / MESH_DIR / f"{obj.name}.obj", obj_bytes(m.vertices, m.faces, obj.name))
    return errors


def _csv(rows: list[list], header: list[str]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue().encode()


def write_split_lists(out: Path, plan: Plan, ok: set[str]) -> dict[str, int]:
    """``{all,train,val,test}_list_withoutcleanwater.csv``: header ``name``, rows ``<name>.mat`` of the
    samples with k >= 1 that were written, sorted; split by object. Returns the row counts."""
    rows = {k: [] for k in ("all",) + SPLITS}
    for job in plan.jobs:
        for s in job.samples:
            if s.k >= 1 and s.name in ok:
                rows["all"].append(s.name)
                rows[plan.splits[job.object]].append(s.name)
    for key, names in rows.items():
        atomic_write(out / SPLIT_FILE.format(key), _csv([[f"{n}.mat"] for n in sorted(names)], ["name"]))
    return {k: len(v) for k, v in rows.items()}


def sample_digest(files: dict) -> str:
    """One sha256 over a sample's files: sha256 of the sorted lines '<sha256>  <path>'."""
    return hashlib.sha256("".join(f"{d}  {p}\n" for p, d in sorted(files.items())).encode()).hexdigest()


def write_manifest(out: Path, plan: Plan, records: dict[str, dict]) -> None:
    """``manifest.csv`` (deterministic: no seconds) and ``timings.csv`` (seconds, this run's)."""
    rows, times = [], []
    for job in sorted(plan.jobs, key=lambda j: j.key):
        for s in job.samples:
            rec = records.get(s.name, {"status": "missing", "files": {}, "error": "not rendered"})
            files = rec.get("files") or {}
            mat = next((d for p, d in files.items() if p.endswith(".mat")), "")
            rows.append([s.name, rec["status"], job.object, job.view, s.k, f"{s.dose_ml:.6g}", s.seed,
                         plan.splits[job.object], len(files), mat, sample_digest(files) if files else "",
                         rec.get("error", "")])
            times.append([s.name, rec["status"], rec.get("seconds", ""), rec.get("host", "")])
    rows.sort()
    times.sort()
    atomic_write(out / "manifest.csv", _csv(rows, ["name", "status", "object", "view", "k", "dose_ml", "seed",
                                                   "split", "files", "mat_sha256", "files_sha256", "error"]))
    atomic_write(out / "timings.csv", _csv(times, ["name", "status", "seconds", "host"]))


def update_manifest_row(out: Path, name: str, files: dict) -> None:
    """Set one sample's digests in ``manifest.csv`` (after :func:`record_edit`)."""
    path = out / "manifest.csv"
    if not path.is_file():
        return
    rows = list(csv.reader(io.StringIO(path.read_text())))
    if not rows:
        return
    head = rows[0]
    i_mat, i_all = head.index("mat_sha256"), head.index("files_sha256")
    for row in rows[1:]:
        if row and row[0] == name:
            row[i_mat] = next((d for p, d in files.items() if p.endswith(".mat")), "")
            row[i_all] = sample_digest(files)
    atomic_write(path, _csv(rows[1:], head))


def write_readme(out: Path, plan: Plan, records: dict[str, dict], counts: dict[str, int], command: str) -> None:
    d = plan.description
    n = len(plan.samples())
    ok = sum(1 for s in plan.samples() if records.get(s.name, {}).get("status") == "ok")
    failed = sorted((s.name, records.get(s.name, {}).get("error", "not rendered"))
                    for s in plan.samples() if records.get(s.name, {}).get("status") != "ok")
    split_objs = {k: sorted({o for o, v in plan.splits.items() if v == k}) for k in SPLITS}
    lines = [f"# Synthetic MuS-Polar3D ({plan.mode})", "",
             f"Generated by simscatter {__version__} with:", "", f"    {command}", "",
             f"Scene `{d.get('scene')}` with overrides `{json.dumps(d.get('overrides', {}), sort_keys=True)}`; "
             f"global seed {plan.global_seed}. {ok} of {n} samples written"
             + (f", {len(failed)} failed (see `manifest.csv`)." if failed else "."), ""]
    if plan.jobs:
        from ..config import load_scene
        from ..quality import describe, preset_entry
        spec = load_scene(plan.jobs[0].scene_path).with_overrides(d.get("overrides", {}))
        r = spec.render
        lines += [f"Render quality: {r.spp} spp, denoiser {r.denoise}"
                  + (f" ({r.denoise_images} analyzer images, {r.denoise_quality})" if r.denoise != "off" else "")
                  + f"; {describe(preset_entry(spec))} (each sidecar's `quality` and `denoise`).", ""]
    if plan.mode == "sweep":
        lines += [f"Objects x views x doses: {len(plan.objects)} x {len(d['views'])} ({', '.join(d['views'])}) x "
                  f"{len(d['doses_ml'])} doses {d['doses_ml']} ml (k = dose / 10 ml as in the real dataset, k = 0 clean "
                  "water" + ("" if all_real(d["doses_ml"]) else "; doses that are not multiples of 10 ml take the "
                             "next free k above, and only their sidecar's dose_ml says their dose") + ").", ""]
    else:
        lines += [f"{d['count']} randomized samples, each with its clean reference (k = 0; the turbid one is "
                  f"k = 1), objects taken in turn. Drawn per sample from its own generator: the material "
                  f"within its class ranges, the view, "
                  + (f"the turbidity uniformly in {d['ntu_range']} NTU (its dose from the scene's curve)"
                     if "ntu_range" in d else f"the dose uniformly in {d['dose_range_ml']} ml")
                  + ", the object's pose, texture class, "
                  f"scale and offset and lighting in {json.dumps(d['ranges'], sort_keys=True)}; recorded in "
                  "each sidecar under `sweep.sampled`.", ""]
    lines += ["Objects (material class, split):", ""]
    lines += [f"- {o['name']}: `{Path(o['shape']).name}`, {Path(o['material']).name}" for o in d["objects"]]
    lines += ["", "Split by object (ratios train:val:test " + ":".join(f"{r:g}" for r in d["ratios"])
              + ", shuffled with the seed): " + "; ".join(f"{k} = {', '.join(v) or '-'}" for k, v in split_objs.items()),
              "", "| list | rows |", "|---|---|"]
    lines += [f"| `{SPLIT_FILE.format(k)}` | {v} |" for k, v in counts.items()]
    lines += ["", "## Files", "",
              "- `MuS-Polar3D_Pol/<name>/{0,45,90,135,mask,Normal_gt}.png`, `MuS-Polar3D_Mat/<name>.mat` and "
              "`<name>.json` (sidecar: everything needed to reproduce the sample) as in the real dataset. The "
              ".mat keys: images, CleanWater, I_Normal_gt, mask, P, AoLP (AoP / pi, in [0, 1)), AoLP_rad, DoLP, "
              "IrawD, IrawS, Diffuse, Specular1, Specular2 (polarization priors: simscatter/priors.py and the "
              "sidecar's conventions.mat_keys), enhanced_images, depth; with `--separate` also I_diffuse_render and "
              "I_specular_render (the renderer's own split, simscatter/separation.py).",
              "- `MuS-Polar3D_Raw/<Object>_<view>/{mask.png, Normal_gt.png, normal.exr}` as in the real dataset "
              "(normal.exr: float32 R, G, B = camera-frame normal x, y, z), with the raw mosaics when the "
              "scene's camera.mosaic is on.",
              "- `MuS-Polar3D_EXR/<name>.exr` (with `--exr`): Stokes S0-S3 before the sensor model, depth Z [m], "
              "normals N.X/N.Y/N.Z, mask (simscatter/writers/exr.py).",
              "- `simscatter export --dataset . --for mus-polar3d|my-net|ud-sfpnet|mamba-sfp --out TREE`: the "
              "paths the authors' training repositories read.",
              "- `MuS-Polar3D_3D/<Object>.obj`: each base object's mesh as used, normalised (metres).",
              "- `MuS-Polar3D_Truth/<name>.npz` (with `--truth`): the oracle's true direct transmission t, "
              "the object light's transmission t_object and the backscatter B (simscatter/writers/truth.py).",
              "- `manifest.csv`: per sample status, seed, split, sha256 of the .mat and of all its files, error.",
              "- `timings.csv`: seconds per sample (the only file that differs between identical runs, with "
              "the state folder `.simscatter/`).", "",
              "## How", "",
              "- The clean capture (k = 0) and the ground truth are rendered once per object-view and reused for "
              "every dose (CleanWater, mask, normals, depth, exposure gain).",
              "- Seeds: every sample's render seed is derived from (global seed, object, view, k) with numpy's "
              "SeedSequence over sha256 words (never Python's hash). With correlated sampling"
              + (" (on)" if d.get("correlated_sampling", True) else " (off)") + " every dose of an object-view "
              "uses the k = 0 seed, so the dose trend is smooth; sensor noise is seeded per dose.",
              "- Rerunning the same command completes an interrupted run; the result is byte-identical.", ""]
    if failed:
        lines += ["## Failed", ""] + [f"- {nm}: {err}" for nm, err in failed] + [""]
    atomic_write(out / "README.md", "\n".join(lines).encode())


def record_edit(out: Path, name: str, paths, why: str) -> bool:
    """After simscatter itself rewrote some of a finished sample's files (``evaluate --enhance``):
    a new journal record with their digests, and the manifest's row to match, so a rerun of the
    sweep keeps the sample instead of taking the change for damage. Returns False where ``out`` is
    no sweep or holds no finished record of ``name`` (nothing to update)."""
    journal = Journal(out)
    rec = journal.read().get(name) if journal.path.exists() else None
    if not rec or rec.get("status") != "ok" or not rec.get("files"):
        return False
    files = dict(rec["files"])
    for p in paths:
        rel = Path(p).resolve().relative_to(Path(out).resolve()).as_posix()
        if rel in files:
            files[rel] = file_sha256(Path(p))
    journal.append(dict(rec, files=files, edited=why))
    update_manifest_row(out, name, files)
    return True
