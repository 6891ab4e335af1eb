"""``simscatter table3``: the MuS-Polar3D paper's Table III (descattering quality) on a dataset.

The paper scores each method's output against the clear-water image of the same object and view
by PSNR and SSIM on its test samples, which exclude the 0 ml captures (its samples span 10-60 ml).
Here: every sample with 10 <= dose <= 60 ml, the frame metrics of :mod:`simscatter.descatter.metrics`
(``psnr_frame_db``, ``ssim_frame``) as :func:`simscatter.descatter.evaluate.evaluate` computes them,
averaged over the samples, beside the paper's numbers (Table III: Raw Data, Retinex and DCP, the
only ones of its methods that are built in here; the learning-based ones need trained networks) and
the differences. The full evaluation report (``report.md``, CSVs) is written to the same folder;
``table3.md`` and ``table3.csv`` hold the comparison.
"""
from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_write
from .config import SpecError

MD_NAME = "table3.md"
CSV_NAME = "table3.csv"
DOSE_RANGE_ML = (10.0, 60.0)
#: the MuS-Polar3D paper, Table III: (PSNR [dB], SSIM) of the built-in methods' counterparts
PAPER = {"identity": (15.48, 0.5248), "retinex": (12.25, 0.4286), "dcp": (21.40, 0.8541)}
#: the twin's targets: raw within these of the paper; DCP above raw, Retinex below
RAW_TOL_DB = 1.0
RAW_TOL_SSIM = 0.05


@dataclass
class Row:
    method: str
    label: str
    n_ok: int
    n: int
    psnr_db: float | None
    ssim: float | None
    paper_psnr_db: float | None
    paper_ssim: float | None

    @property
    def d_psnr_db(self):
        return None if self.psnr_db is None or self.paper_psnr_db is None else self.psnr_db - self.paper_psnr_db

    @property
    def d_ssim(self):
        return None if self.ssim is None or self.paper_ssim is None else self.ssim - self.paper_ssim


@dataclass
class Table3:
    dataset: str
    rows: list
    doses_ml: list          # doses averaged over
    n_samples: int
    checks: list            # (what, passed: bool | None, detail)


def rows_from(image_rows: list, methods: list) -> tuple[list, list, int]:
    """The table's rows from :func:`evaluate`'s per-sample rows (only 10-60 ml samples count)."""
    from .descatter.methods import LABELS
    lo, hi = DOSE_RANGE_ML
    inside = [r for r in image_rows if r["dose_ml"] != "" and lo - 1e-9 <= float(r["dose_ml"]) <= hi + 1e-9]
    if not inside:
        raise SpecError(f"no sample with a dose in {lo:g}-{hi:g} ml could be evaluated (Table III averages over those)")
    doses = sorted({float(r["dose_ml"]) for r in inside})
    n_samples = len({r["name"] for r in inside})
    out = []
    for m in methods:
        rs = [r for r in inside if r["method"] == m]
        ok = [r for r in rs if r["status"] == "ok"]
        paper = PAPER.get(m, (None, None))
        out.append(Row(method=m, label=LABELS.get(m, m), n_ok=len(ok), n=len(rs),
                       psnr_db=float(np.mean([r["psnr_frame_db"] for r in ok])) if ok else None,
                       ssim=float(np.mean([r["ssim_frame"] for r in ok])) if ok else None,
                       paper_psnr_db=paper[0], paper_ssim=paper[1]))
    return out, doses, n_samples


def checks(rows: list) -> list:
    """The paper's pattern: raw within RAW_TOL of the paper; DCP above raw; Retinex below raw."""
    by = {r.method: r for r in rows}
    out = []
    raw = by.get("identity")
    if raw is None or raw.psnr_db is None:
        return [("raw data scored", False, "no raw-data (identity) result")]
    out.append((f"raw PSNR within {RAW_TOL_DB:g} dB of the paper", abs(raw.d_psnr_db) <= RAW_TOL_DB,
                f"{raw.d_psnr_db:+.2f} dB"))
    out.append((f"raw SSIM within {RAW_TOL_SSIM:g} of the paper", abs(raw.d_ssim) <= RAW_TOL_SSIM,
                f"{raw.d_ssim:+.4f}"))
    for m, sign, word in (("dcp", 1, "above"), ("retinex", -1, "below")):
        r = by.get(m)
        if r is None or r.psnr_db is None:
            out.append((f"{m} {word} raw", None, "not evaluated"))
            continue
        dp, ds = r.psnr_db - raw.psnr_db, r.ssim - raw.ssim
        out.append((f"{r.label} {word} raw in PSNR (paper {PAPER[m][0] - PAPER['identity'][0]:+.2f} dB)",
                    sign * dp > 0, f"{dp:+.2f} dB"))
        out.append((f"{r.label} {word} raw in SSIM (paper {PAPER[m][1] - PAPER['identity'][1]:+.4f})",
                    sign * ds > 0, f"{ds:+.4f}"))
    return out


def _f(v, digits):
    return "-" if v is None else f"{v:.{digits}f}"


def _d(v, digits):
    return "-" if v is None else f"{v:+.{digits}f}"


def markdown(t: Table3) -> str:
    lines = ["# Table III (MuS-Polar3D paper) on this dataset", "",
             f"Dataset `{t.dataset}`: {t.n_samples} samples at {', '.join(f'{d:g}' for d in t.doses_ml)} ml "
             f"(the paper's test samples span 10-60 ml). PSNR [dB] and SSIM over the frame against `CleanWater`, "
             "the mean over the samples (simscatter/descatter/metrics.py: SSIM Gaussian sigma 1.5, K1 0.01, "
             "K2 0.03, data range 1). Paper: its Table III; the learning-based methods there are not built in.", "",
             "| method | PSNR [dB] | paper | diff | SSIM | paper | diff | samples |",
             "|---|---|---|---|---|---|---|---|"]
    for r in t.rows:
        lines.append(f"| {r.label} | {_f(r.psnr_db, 2)} | {_f(r.paper_psnr_db, 2)} | {_d(r.d_psnr_db, 2)} | "
                     f"{_f(r.ssim, 4)} | {_f(r.paper_ssim, 4)} | {_d(r.d_ssim, 4)} | {r.n_ok}/{r.n} |")
    lines += ["", "| check | result | value |", "|---|---|---|"]
    for what, ok, detail in t.checks:
        lines.append(f"| {what} | {'-' if ok is None else ('yes' if ok else 'no')} | {detail} |")
    return "\n".join(lines) + "\n"


def csv_bytes(t: Table3) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["method", "label", "n_ok", "n", "psnr_frame_db", "paper_psnr_db", "diff_psnr_db",
                "ssim_frame", "paper_ssim", "diff_ssim", "doses_ml"])
    doses = ";".join(f"{d:g}" for d in t.doses_ml)
    for r in t.rows:
        w.writerow([r.method, r.label, r.n_ok, r.n, _f(r.psnr_db, 4), _f(r.paper_psnr_db, 2), _d(r.d_psnr_db, 4),
                    _f(r.ssim, 4), _f(r.paper_ssim, 4), _d(r.d_ssim, 4), doses])
    return buf.getvalue().encode()


def _named_dose(path: Path) -> float:
    """A sample's dose as the evaluation reads it: its sidecar's dose_ml, else k x 10 ml."""
    import json

    from .descatter.evaluate import DOSE_STEP_ML
    side = path.with_suffix(".json")
    try:
        d = json.loads(side.read_text()).get("dose_ml") if side.is_file() else None
    except (ValueError, OSError, AttributeError):
        d = None
    if isinstance(d, (int, float)) and not isinstance(d, bool):
        return float(d)
    return int(path.stem.rsplit("_", 1)[1]) * DOSE_STEP_ML


def table3(dataset_dir, methods: list, out_dir, log=print) -> Table3:
    """Evaluate ``methods`` (simscatter.descatter.methods.Method) on the dataset (the full report goes
    to ``out_dir``), then write ``table3.md`` and ``table3.csv`` there."""
    from .descatter import evaluate as ev
    lo, hi = DOSE_RANGE_ML
    doses_named = [_named_dose(p) for p in ev.sample_paths(dataset_dir)]
    if not any(lo - 1e-9 <= d <= hi + 1e-9 for d in doses_named):
        raise SpecError(f"--dataset {dataset_dir}: no sample with a dose in {lo:g}-{hi:g} ml (Table III averages "
                        f"over those; doses here: {', '.join(f'{d:g}' for d in sorted(set(doses_named)))} ml)")
    res = ev.evaluate(dataset_dir, methods, [], out_dir, heatmaps=0, log=log)
    rows, doses, n = rows_from(res.image_rows, [m.name for m in methods])
    t = Table3(dataset=str(dataset_dir), rows=rows, doses_ml=doses, n_samples=n, checks=checks(rows))
    out = Path(out_dir)
    atomic_write(out / CSV_NAME, csv_bytes(t))
    atomic_write(out / MD_NAME, markdown(t).encode())
    return t
