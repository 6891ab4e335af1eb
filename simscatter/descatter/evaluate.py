"""``simscatter evaluate``: descattering methods and normal predictors scored against ground truth.

Reads a dataset in the MuS-Polar3D layout (``MuS-Polar3D_Mat/<name>.mat`` + optional JSON sidecars
and ``MuS-Polar3D_Truth/<name>.npz``), evaluates every sample with k >= 1 (k = 0 is the clean
reference itself), and writes to the output folder:

- ``report.md``: per-dose and overall tables (like the paper's Tables III-V), notes, failures;
- ``image_metrics.csv`` (per sample and method), ``image_per_dose.csv``, ``normal_metrics.csv``
  (per sample, predictor and input method), ``normal_per_dose.csv``;
- ``metrics_vs_dose.png``, ``normal_mae_vs_dose.png`` and ``heatmaps/<name>.png`` for a few samples.

A method that raises, returns the wrong shape or non-finite values, or a command that fails, is
recorded for that sample (status ``failed`` and the message) and the evaluation goes on. Everything
is deterministic: no timestamps, fixed float formatting, PNGs without metadata.
"""
from __future__ import annotations

import csv
import io
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.io

from .._atomic import atomic_write, staging_dir
from ..config import SpecError
from ..writers.naming import DOSE_STEP_ML  # k x 10 ml: the real dataset's names (a sample without a sidecar)
from . import metrics as M
from .methods import Method, MethodFailed, MethodSkipped, check_output
from ..writers.truth import TRUTH_DIR, TruthMaps, read_truth, truth_path

MAT_DIR = "MuS-Polar3D_Mat"
_NAME = re.compile(r"^(?P<object>[^_]+)_(?P<view>[^_]+)_(?P<k>\d+)$")
_MAT_HEADER = b"MATLAB 5.0 MAT-file, Platform: posix, Created by: simscatter"


@dataclass
class Sample:
    name: str
    object: str
    view: str
    dose_index: int
    dose_ml: float
    images: np.ndarray       # (H, W, 4) float64
    clean: np.ndarray        # (H, W, 4) float64 CleanWater
    mask: np.ndarray         # (H, W) bool
    normal_u8: np.ndarray    # (H, W, 3) uint8
    sidecar: dict | None
    truth: TruthMaps | None
    mat_path: Path

    def meta(self) -> dict:
        return {"name": self.name, "dose_ml": self.dose_ml, "dose_index": self.dose_index, "mask": self.mask,
                "sidecar": self.sidecar, "truth": self.truth}


def sample_paths(dataset_dir: str | Path) -> list[Path]:
    """The dataset's .mat files with k >= 1, sorted by name."""
    d = Path(dataset_dir) / MAT_DIR
    if not d.is_dir():
        raise SpecError(f"--dataset {dataset_dir}: no {MAT_DIR}/ folder (expected the MuS-Polar3D layout)")
    out = []
    for p in sorted(d.glob("*.mat")):
        m = _NAME.match(p.stem)
        if m and int(m["k"]) >= 1:
            out.append(p)
    if not out:
        raise SpecError(f"--dataset {dataset_dir}: no samples <Object>_<view>_<k>.mat with k >= 1 in {MAT_DIR}/")
    return out


class BadSample(SpecError):
    """A sample whose files cannot be evaluated (the message says why); it is reported as failed."""


def load_sample(path: Path) -> Sample:
    """A sample's .mat, sidecar and truth, validated: raises :class:`BadSample` with the reason."""
    m = _NAME.match(path.stem)
    try:
        mat = scipy.io.loadmat(path)
    except Exception as exc:  # noqa: BLE001 - unreadable file is bad input
        raise BadSample(f"{path}: not a readable .mat file ({exc})") from None
    for key in ("images", "CleanWater", "mask", "I_Normal_gt"):
        if key not in mat:
            raise BadSample(f"{path}: missing key '{key}'")
    images = np.asarray(mat["images"], np.float64)
    clean = np.asarray(mat["CleanWater"], np.float64)
    mask = np.asarray(mat["mask"])
    normal = np.asarray(mat["I_Normal_gt"])
    if images.ndim != 3 or images.shape[2] != 4 or clean.shape != images.shape:
        raise BadSample(f"{path}: images/CleanWater must both be (H, W, 4)")
    hw = images.shape[:2]
    if mask.shape != hw or normal.shape != hw + (3,):
        raise BadSample(f"{path}: mask {mask.shape} / I_Normal_gt {normal.shape} do not match the images' {hw}")
    if min(hw) < M.SSIM_WINDOW_PX:
        raise BadSample(f"{path}: images {hw[0]}x{hw[1]} are smaller than SSIM's {M.SSIM_WINDOW_PX} px window")
    for key, arr in (("images", images), ("CleanWater", clean)):
        if not np.isfinite(arr).all():
            raise BadSample(f"{path}: {int((~np.isfinite(arr)).sum())} non-finite values (NaN/Inf) in '{key}'")
    mask = mask.astype(bool)
    if not mask.any():
        raise BadSample(f"{path}: the mask is empty (no object pixel to score)")
    side_p = path.with_suffix(".json")
    sidecar = None
    if side_p.is_file():
        try:
            sidecar = json.loads(side_p.read_text())
        except (ValueError, OSError) as exc:
            raise BadSample(f"{side_p}: not readable JSON ({exc})") from None
        dose = sidecar.get("dose_ml") if isinstance(sidecar, dict) else None
        if isinstance(dose, bool) or not isinstance(dose, (int, float)) or not np.isfinite(dose):
            raise BadSample(f"{side_p}: not a sample sidecar (a JSON object with a numeric 'dose_ml')")
    k = int(m["k"])
    dose = float(sidecar["dose_ml"]) if sidecar else k * DOSE_STEP_ML
    tp = truth_path(path.parent.parent, path.stem)
    truth = None
    if tp.is_file():
        try:
            truth = read_truth(tp)
        except Exception as exc:  # noqa: BLE001 - a truncated zip raises several types
            raise BadSample(f"{tp}: not a readable truth file ({type(exc).__name__}: {exc})") from None
        if truth.t.shape != hw or truth.B.shape != images.shape:
            raise BadSample(f"{tp}: truth maps {truth.t.shape} do not match the images' {hw}")
    return Sample(name=path.stem, object=m["object"], view=m["view"], dose_index=k, dose_ml=dose,
                  images=images, clean=clean, mask=mask, normal_u8=normal,
                  sidecar=sidecar, truth=truth, mat_path=path)


@dataclass
class Outcome:
    status: str              # ok, failed, skipped
    message: str = ""
    output: np.ndarray | None = None


def run(method: Method, images: np.ndarray, meta: dict, shape: tuple) -> Outcome:
    try:
        out = method.fn(np.array(images, np.float32), meta)
        return Outcome("ok", output=check_output(out, shape))
    except MethodSkipped as exc:
        return Outcome("skipped", str(exc))
    except (Exception, SystemExit) as exc:  # noqa: BLE001 - a method may raise anything: report it, go on
        msg = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        if isinstance(exc, MethodFailed):  # "<type>: <message>" from the method's own process
            return Outcome("failed", msg)
        return Outcome("failed", f"{type(exc).__name__}: {msg}" if msg else type(exc).__name__)


@dataclass
class Results:
    image_rows: list = field(default_factory=list)
    normal_rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    methods: list = field(default_factory=list)
    predictors: list = field(default_factory=list)
    doses: list = field(default_factory=list)
    bad_samples: list = field(default_factory=list)  # (name, reason): files that could not be evaluated


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4f}"
    return str(v)


def evaluate(dataset_dir, methods: list[Method], predictors: list[Method], out_dir, *, heatmaps: int = 2,
             enhance: str | None = None, log=print) -> Results:
    """Evaluate ``methods`` (and each predictor on each method's output) on the dataset; write the
    report files to ``out_dir``. ``enhance``: a method name whose output fills ``enhanced_images``."""
    paths = sample_paths(dataset_dir)
    res = Results(methods=[m.name for m in methods], predictors=[p.name for p in predictors])
    res.notes += M.optional_metrics_note()
    heat = _heatmap_choice(paths, heatmaps)
    heat_data = {}
    doses = set()
    no_truth = 0
    for p in paths:
        try:
            s = load_sample(p)
        except BadSample as exc:  # reported as failed for every method and predictor, with the reason
            nm = _NAME.match(p.stem)
            base = {"name": p.stem, "object": nm["object"], "view": nm["view"], "dose_index": int(nm["k"]),
                    "dose_ml": "", "status": "failed", "message": f"sample: {exc}"}
            res.image_rows += [dict(base, method=m.name) for m in methods]
            res.normal_rows += [dict(base, predictor=pr.name, input=m.name) for pr in predictors for m in methods]
            res.bad_samples.append((p.stem, str(exc)))
            log(f"{p.stem}: cannot be evaluated: {exc}")
            continue
        doses.add((s.dose_index, s.dose_ml))
        no_truth += s.truth is None
        base = {"name": s.name, "object": s.object, "view": s.view, "dose_index": s.dose_index, "dose_ml": s.dose_ml}
        gt_n = M.decode_normals(s.normal_u8)
        outputs = {}
        for m in methods:
            o = run(m, s.images, s.meta(), s.images.shape)
            row = dict(base, method=m.name, status=o.status, message=o.message)
            if o.status == "ok":
                row.update(M.image_metrics(o.output, s.clean, s.mask))
                outputs[m.name] = o.output
            res.image_rows.append(row)
            if o.status == "failed":
                log(f"{s.name}: method {m.name} failed: {o.message}")
        normals = {}
        for pr in predictors:
            for m in methods:
                row = dict(base, predictor=pr.name, input=m.name)
                if m.name not in outputs:
                    row.update(status="skipped", message=f"no output from method {m.name}")
                else:
                    o = run(pr, outputs[m.name], s.meta(), s.images.shape[:2] + (3,))
                    row.update(status=o.status, message=o.message)
                    if o.status == "ok":
                        row.update(M.normal_metrics(o.output, gt_n, s.mask))
                        normals[(pr.name, m.name)] = o.output
                    elif o.status == "failed":
                        log(f"{s.name}: predictor {pr.name} on {m.name} failed: {o.message}")
                res.normal_rows.append(row)
        if enhance and enhance in outputs:
            write_enhanced(s.mat_path, outputs[enhance])
            from ..sweep.layout import record_edit  # a sweep's journal and manifest follow the change
            record_edit(Path(dataset_dir), s.name, [s.mat_path], f"evaluate --enhance {enhance}")
        if s.name in heat:
            heat_data[s.name] = (s, outputs, normals, gt_n)
    res.doses = sorted(doses)
    if no_truth and any(m.name == "oracle" for m in methods):
        res.notes.append(f"oracle: skipped on {no_truth} of {len(paths)} samples without a truth file "
                         f"({TRUTH_DIR}/<name>.npz); `simscatter evaluate --make-truth` computes them from the sidecars")
    write_reports(res, Path(out_dir), heat_data)
    return res


def _heatmap_choice(paths: list[Path], n: int) -> set:
    """The highest-dose sample of the first ``n`` object-views."""
    best = {}
    for p in paths:
        m = _NAME.match(p.stem)
        key = (m["object"], m["view"])
        if key not in best or int(m["k"]) > best[key][0]:
            best[key] = (int(m["k"]), p.stem)
    return {best[k][1] for k in sorted(best)[:max(n, 0)]}


def write_enhanced(mat_path: Path, enhanced: np.ndarray) -> None:
    """Replace ``enhanced_images`` in a sample's .mat (atomically; the other keys are kept)."""
    mat = scipy.io.loadmat(mat_path)
    arrays = {k: v for k, v in mat.items() if not k.startswith("__")}
    arrays["enhanced_images"] = np.clip(enhanced, 0.0, 1.0).astype(np.float32)
    if "mask" in arrays:
        arrays["mask"] = arrays["mask"].astype(bool)
    buf = io.BytesIO()
    scipy.io.savemat(buf, arrays, do_compression=True, format="5")
    data = bytearray(buf.getvalue())
    data[:116] = _MAT_HEADER.ljust(116, b" ")
    atomic_write(mat_path, bytes(data))


# --------------------------------------------------------------------------- aggregation


def aggregate(rows: list, group_keys: tuple, metric_keys: tuple) -> list:
    """Mean of ``metric_keys`` over the ok rows of each group (and per group over all k >= 1 doses:
    dose_index 'all'); counts of ok/failed/skipped rows."""
    groups: dict = {}
    for r in rows:
        for dk in (r["dose_index"], "all"):
            key = tuple(r[k] for k in group_keys) + (dk,)
            groups.setdefault(key, []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: (tuple(str(x) for x in k[:-1]), k[-1] == "all",
                                             k[-1] if k[-1] != "all" else 0)):
        rs = groups[key]
        ok = [r for r in rs if r["status"] == "ok"]
        row = dict(zip(group_keys + ("dose_index",), key))
        row["dose_ml"] = next((r["dose_ml"] for r in rs if r["dose_ml"] != ""), "") if key[-1] != "all" else "all"
        row.update(n_ok=len(ok), n_failed=sum(r["status"] == "failed" for r in rs),
                   n_skipped=sum(r["status"] == "skipped" for r in rs))
        for mk in metric_keys:
            row[mk] = float(np.mean([r[mk] for r in ok])) if ok else ""
        out.append(row)
    return out


def _csv(rows: list, keys: list) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for r in rows:
        w.writerow([_fmt(r.get(k, "")) for k in keys])
    return buf.getvalue().encode()


def _cell(row: dict | None, key: str, digits: int) -> str:
    if row is None:
        return "-"
    if row["n_ok"] == 0:
        return "failed" if row["n_failed"] else "skipped"
    v = f"{row[key]:.{digits}f}"
    bad = row["n_failed"] + row["n_skipped"]
    return f"{v} ({row['n_ok']}/{row['n_ok'] + bad})" if bad else v


def markdown(res: Results, img_agg: list, nrm_agg: list) -> str:
    from .methods import LABELS

    def label(m):
        return LABELS.get(m, m).replace("|", "/")
    doses = res.doses
    lines = ["# Descattering evaluation", ""]
    n_samples = len({r["name"] for r in res.image_rows})
    lines += [f"{n_samples} samples (k >= 1) at doses {', '.join(f'{d:g}' for _, d in doses)} ml; "
              f"methods: {', '.join(res.methods)}; normal predictors: {', '.join(res.predictors) or 'none'}.",
              "", "Metrics: PSNR [dB] and SSIM against `CleanWater` in the object mask and over the frame "
              "(SSIM: Gaussian window sigma 1.5 px, K1 0.01, K2 0.03, data range 1, population covariances, "
              "as MATLAB's `ssim`; outputs clipped to [0, 1]; PSNR capped at 100 dB). 'all' = mean over every "
              "sample with k >= 1. A cell 'v (a/b)' averages the a of b samples on which the method ran.", ""]
    idx = {(r["method"], r["dose_index"]): r for r in img_agg}
    header = "| method | " + " | ".join(f"{d:g} ml" for _, d in doses) + " | all |"
    sep = "|---|" + "---|" * (len(doses) + 1)
    for key, title, digits in (("psnr_mask_db", "PSNR in the mask [dB]", 2), ("ssim_mask", "SSIM in the mask", 4),
                               ("psnr_frame_db", "PSNR over the frame [dB]", 2), ("ssim_frame", "SSIM over the frame", 4)):
        lines += [f"## {title}", "", header, sep]
        for m in res.methods:
            cells = [_cell(idx.get((m, k)), key, digits) for k, _ in doses] + [_cell(idx.get((m, "all")), key, digits)]
            lines.append(f"| {label(m)} | " + " | ".join(cells) + " |")
        lines.append("")
    if res.predictors:
        nidx = {(r["predictor"], r["input"], r["dose_index"]): r for r in nrm_agg}
        lines += ["## Normal estimation: mean angular error [deg] per dose", "",
                  "Input = the descattering method whose output the predictor reads ('Raw data' = without "
                  "descattering), as in the paper's Table IV/V. Angular error as the MuS-Polar3D code computes it "
                  "(per image over the mask, then the mean over images).", "",
                  "| predictor | input | " + " | ".join(f"{d:g} ml" for _, d in doses) + " | all |",
                  "|---|---|" + "---|" * (len(doses) + 1)]
        for pr in res.predictors:
            for m in res.methods:
                cells = [_cell(nidx.get((pr, m, k)), "mae_deg", 2) for k, _ in doses]
                cells.append(_cell(nidx.get((pr, m, "all")), "mae_deg", 2))
                lines.append(f"| {label(pr)} | {label(m)} | " + " | ".join(cells) + " |")
        lines += ["", "## Normal estimation over all doses", "",
                  "| predictor | input | mean [deg] | median [deg] | RMSE [deg] | < 11.25 deg [%] | < 22.5 deg [%] | < 30 deg [%] |",
                  "|---|---|---|---|---|---|---|---|"]
        for pr in res.predictors:
            for m in res.methods:
                r = nidx.get((pr, m, "all"))
                cells = [_cell(r, k, 2) for k in M.NORMAL_KEYS]
                lines.append(f"| {label(pr)} | {label(m)} | " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["## Notes", ""] + [f"- {n}" for n in res.notes] + [""]
    fails = [r for r in res.image_rows if r["status"] == "failed"]
    fails += [dict(r, method=f"{r['predictor']} on {r['input']}") for r in res.normal_rows if r["status"] == "failed"]
    lines += ["## Failures", ""]
    if res.bad_samples:
        lines += [f"{len(res.bad_samples)} samples could not be evaluated (every method counts them as failed):", "",
                  "| sample | reason |", "|---|---|"]
        lines += [f"| {n} | {why.replace('|', '/')} |" for n, why in res.bad_samples] + [""]
        fails = [r for r in fails if not r["message"].startswith("sample: ")]
    if fails:
        lines += ["| sample | method | error |", "|---|---|---|"]
        lines += [f"| {r['name']} | {r['method']} | {r['message'].replace('|', '/')} |" for r in fails]
    elif not res.bad_samples:
        lines.append("none")
    skipped = sorted({(r["method"], r["message"]) for r in res.image_rows if r["status"] == "skipped"})
    if skipped:
        lines += ["", "Skipped: " + "; ".join(f"{m}: {msg}" for m, msg in skipped)]
    return "\n".join(lines) + "\n"


def write_reports(res: Results, out: Path, heat_data: dict) -> list[Path]:
    """All report files, written to a staging folder and moved into place."""
    out.mkdir(parents=True, exist_ok=True)
    with staging_dir(out, "report") as stage:
        base = ["name", "object", "view", "dose_index", "dose_ml"]
        img_agg = aggregate(res.image_rows, ("method",), M.IMAGE_KEYS)
        nrm_agg = aggregate(res.normal_rows, ("predictor", "input"), M.NORMAL_KEYS)
        counts = ["n_ok", "n_failed", "n_skipped"]
        files = {
            "image_metrics.csv": _csv(res.image_rows, base + ["method", "status"] + list(M.IMAGE_KEYS) + ["message"]),
            "image_per_dose.csv": _csv(img_agg, ["method", "dose_index", "dose_ml"] + counts + list(M.IMAGE_KEYS)),
            "normal_metrics.csv": _csv(res.normal_rows, base + ["predictor", "input", "status"] + list(M.NORMAL_KEYS) + ["message"]),
            "normal_per_dose.csv": _csv(nrm_agg, ["predictor", "input", "dose_index", "dose_ml"] + counts + list(M.NORMAL_KEYS)),
            "report.md": markdown(res, img_agg, nrm_agg).encode(),
        }
        for name, data in files.items():
            (stage / name).write_bytes(data)
        from . import plots
        plots.metrics_vs_dose(stage / "metrics_vs_dose.png", res, img_agg)
        if res.predictors:
            plots.normal_vs_dose(stage / "normal_mae_vs_dose.png", res, nrm_agg)
        if heat_data:
            (stage / "heatmaps").mkdir()
            for name, (s, outputs, normals, gt_n) in sorted(heat_data.items()):
                plots.heatmap(stage / "heatmaps" / f"{name}.png", s, outputs, normals, gt_n, res)
        written = []
        for p in sorted(stage.rglob("*")):
            if p.is_file():
                dst = out / p.relative_to(stage)
                dst.parent.mkdir(parents=True, exist_ok=True)
                os.replace(p, dst)
                written.append(dst)
        return written
