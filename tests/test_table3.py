"""simscatter table3: the paper's Table III on a tiny hand-made dataset (no rendering)."""
from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from simscatter import table3 as t3
from simscatter.descatter import metrics as M

H, W = 20, 24


def _write(root: Path, name: str, images, clean, mask, dose_ml=None):
    d = root / "MuS-Polar3D_Mat"
    d.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(d / f"{name}.mat", {"images": images.astype(np.float32), "CleanWater": clean.astype(np.float32),
                                         "mask": mask, "I_Normal_gt": np.full((H, W, 3), 128, np.uint8)})
    if dose_ml is not None:
        (d / f"{name}.json").write_text(json.dumps({"dose_ml": dose_ml}))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """One object-view: a textured clean frame, doses k = 0..7 (k x 10 ml) as the clean frame
    attenuated and veiled more with k, plus noise; the 70 ml sample must not enter the table."""
    root = tmp_path_factory.mktemp("t3")
    rng = np.random.default_rng(3)
    yy, xx = np.mgrid[0:H, 0:W]
    mask = ((yy - H / 2) ** 2 + (xx - W / 2) ** 2) < 36
    clean = np.where(mask, 0.5 + 0.2 * np.sin(xx / 2.0), 0.03)[..., None] * np.ones(4)
    clean = clean + rng.normal(0, 0.01, clean.shape)
    clean = np.clip(clean, 0, 1)
    imgs = {}
    for k in range(8):
        t = np.exp(-0.15 * k)
        im = np.clip(clean * t + 0.3 * (1 - t) + rng.normal(0, 0.02, clean.shape), 0, 1)
        imgs[k] = im
        _write(root, f"Ball_front_{k}", im, clean, mask)
    return root, clean, mask, imgs


def test_table3_averages_the_frame_metrics_over_10_to_60_ml_beside_the_paper(dataset, tmp_path):
    from simscatter.descatter.methods import load_method
    root, clean, mask, imgs = dataset
    out = tmp_path / "report"
    t = t3.table3(root, [load_method(m) for m in ("identity", "dcp", "retinex")], out, log=lambda *a: None)
    assert t.doses_ml == [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]  # 0 and 70 ml left out
    raw = next(r for r in t.rows if r.method == "identity")
    exp_psnr = np.mean([M.psnr_db(np.clip(imgs[k], 0, 1), clean) for k in range(1, 7)])
    exp_ssim = np.mean([M.ssim(np.clip(imgs[k], 0, 1), clean) for k in range(1, 7)])
    assert raw.n_ok == raw.n == 6
    assert raw.psnr_db == pytest.approx(exp_psnr, abs=1e-4)  # float32 storage of the .mat
    assert raw.ssim == pytest.approx(exp_ssim, abs=1e-4)
    assert raw.paper_psnr_db == 15.48 and raw.paper_ssim == 0.5248
    assert raw.d_psnr_db == pytest.approx(raw.psnr_db - 15.48)
    # the 70 ml sample is darker still: including it would lower the mean
    with_70 = np.mean([M.psnr_db(np.clip(imgs[k], 0, 1), clean) for k in range(1, 8)])
    assert abs(with_70 - raw.psnr_db) > 0.05
    md = (out / t3.MD_NAME).read_text()
    assert "| Raw data | " in md and "15.48" in md and "0.8541" in md and "12.25" in md
    rows = list(csv.DictReader((out / t3.CSV_NAME).open()))
    assert [r["method"] for r in rows] == ["identity", "dcp", "retinex"]
    assert float(rows[0]["psnr_frame_db"]) == pytest.approx(raw.psnr_db, abs=1e-4)
    assert (out / "report.md").is_file()  # the full evaluation beside it
    checks = {what: ok for what, ok, _ in t.checks}
    assert checks["raw PSNR within 1 dB of the paper"] == (abs(raw.psnr_db - 15.48) <= 1.0)


def test_table3_cli_prints_the_table_and_refuses_a_dataset_without_10_to_60_ml(dataset, tmp_path):
    root, *_ = dataset
    exe = [sys.executable, "-m", "simscatter.cli", "table3"]
    r = subprocess.run(exe + ["--dataset", str(root), "--out", str(tmp_path / "r"), "--method", "identity"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "Table III" in r.stdout and "15.48" in r.stdout
    # only 0 and 70 ml: nothing to average; exit 2, one line, no report folder
    only = tmp_path / "only"
    for k in (0, 7):
        src = root / "MuS-Polar3D_Mat" / f"Ball_front_{k}.mat"
        (only / "MuS-Polar3D_Mat").mkdir(parents=True, exist_ok=True)
        (only / "MuS-Polar3D_Mat" / src.name).write_bytes(src.read_bytes())
    r = subprocess.run(exe + ["--dataset", str(only), "--out", str(tmp_path / "r2")], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("simscatter: error:") and "10-60 ml" in r.stderr
    assert not (tmp_path / "r2").exists()
    r = subprocess.run(exe + ["--dataset", str(tmp_path / "missing"), "--out", str(tmp_path / "r3")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "MuS-Polar3D_Mat" in r.stderr and not (tmp_path / "r3").exists()
