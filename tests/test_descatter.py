"""Descattering evaluation: metrics against closed forms, methods on images synthesized from their
own models, shape from polarization, and the evaluate command (failures, reproducibility, bad input)."""
import json
import os
import re
import sys

import numpy as np
import pytest
import scipy.io

from simscatter import polar, priors
from simscatter.descatter import methods as Me
from simscatter.descatter import metrics as M
from simscatter.descatter import sfp
from simscatter.writers.truth import TruthMaps, read_truth, truth_bytes, write_truth

# ------------------------------------------------------------------------------------------ metrics


def test_psnr_of_a_known_error():
    ref = np.full((20, 30, 4), 0.5)
    pred = ref + np.where(np.indices(ref.shape).sum(axis=0) % 2, 0.01, -0.01)  # MSE = 1e-4 exactly
    assert M.psnr_db(pred, ref) == pytest.approx(40.0, abs=1e-9)
    mask = np.zeros((20, 30), bool)
    mask[:10] = True
    pred2 = pred.copy()
    pred2[~mask] = 0.0  # errors off the mask must not count
    assert M.psnr_db(pred2, ref, mask) == pytest.approx(40.0, abs=1e-9)
    assert M.psnr_db(ref, ref) == M.PSNR_CAP_DB  # finite, never inf


def test_ssim_identical_and_closed_form_for_constant_images():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 1, (32, 27, 4))
    assert M.ssim(a, a) == pytest.approx(1.0, abs=1e-12)
    # constant images: the contrast/structure term is C2/C2 = 1, luminance (2 mu_x mu_y + C1) / (mu_x^2 + mu_y^2 + C1)
    x, y, c1 = 0.5, 0.3, 0.01 ** 2
    expect = (2 * x * y + c1) / (x * x + y * y + c1)
    assert M.ssim(np.full((32, 27), x), np.full((32, 27), y)) == pytest.approx(expect, rel=1e-9)
    mask = np.zeros((32, 27), bool)
    mask[10:20, 8:18] = True
    assert M.ssim(np.full((32, 27), x), np.full((32, 27), y), mask) == pytest.approx(expect, rel=1e-9)
    assert 0.5 < M.ssim(a, np.clip(a + rng.normal(0, 0.1, a.shape), 0, 1)) < 0.99


def _rotate_away(n, deg):
    """Rotate each vector by ``deg`` about an axis perpendicular to it (Rodrigues): the angle is exact."""
    k = np.cross(n, [1.0, 0.0, 0.0])
    k /= np.linalg.norm(k, axis=-1, keepdims=True)
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return n * c + np.cross(k, n) * s + k * np.sum(k * n, axis=-1, keepdims=True) * (1 - c)


def test_normal_metrics_on_known_rotations():
    gt_u8 = np.zeros((10, 12, 3), np.uint8)
    gt_u8[...] = (128, 100, 230)
    gt = M.decode_normals(gt_u8)
    mask = np.ones((10, 12), bool)
    mask[0] = False  # off-mask pixels never count
    pred = np.empty_like(gt)
    pred[:, :6] = _rotate_away(gt[:, :6], 10.0)
    pred[:, 6:] = _rotate_away(gt[:, 6:], 40.0) * 3.0  # a prediction need not be unit length
    pred[0] = -gt[0]
    m = M.normal_metrics(pred, gt_u8 / 255.0 * 2 - 1, mask)
    assert m["mae_deg"] == pytest.approx(25.0, abs=1e-6)
    assert m["median_deg"] == pytest.approx(10.0, abs=1e-6)  # lower median of an even count (torch.median)
    assert m["rmse_deg"] == pytest.approx(np.sqrt((100 + 1600) / 2), abs=1e-6)
    assert (m["acc_11.25_pct"], m["acc_22.5_pct"], m["acc_30_pct"]) == pytest.approx((50.0, 50.0, 50.0))
    assert M.lower_median([4, 1, 3, 2]) == 2


# ------------------------------------------------------------------------------------------ methods


def _disk(h, w, r_frac=0.3):
    yy, xx = np.mgrid[0:h, 0:w]
    cy, cx = (h - 1) / 2, (w - 1) / 2
    return (yy - cy) ** 2 + (xx - cx) ** 2 < (r_frac * min(h, w)) ** 2


def _sk_scene(h=40, w=50, p=0.3, aop_deg=30.0, seed=0):
    """I_t = J_t t + B_inf_t (1 - t) with an unpolarized object J and polarized B_inf; t = 0 off the object."""
    rng = np.random.default_rng(seed)
    mask = _disk(h, w)
    j = np.repeat(rng.uniform(0.2, 0.8, (h, w, 1)) / 2, 4, axis=-1)  # unpolarized: J_t = J / 2
    t = np.where(mask, rng.uniform(0.3, 0.9, (h, w)), 0.0)
    b0 = 0.4
    a = np.radians(aop_deg)
    b_inf = polar.four_angles(np.array([b0, b0 * p * np.cos(2 * a), b0 * p * np.sin(2 * a)]))
    images = j * t[..., None] + b_inf * (1 - t)[..., None]
    return images, j, t, mask, b_inf


def test_schechner_karpel_estimate_and_exact_recovery():
    images, j, t, mask, b_inf = _sk_scene()
    est = Me.schechner_karpel_estimate(images, ~mask)
    assert est.p_scat == pytest.approx(0.3, abs=1e-12)
    assert np.degrees(est.aop_scat_rad) == pytest.approx(30.0, abs=1e-9)
    np.testing.assert_allclose(est.b_inf_images, b_inf, atol=1e-12)
    out, t_hat, b_hat = Me.schechner_karpel(images, ~mask, return_maps=True)
    np.testing.assert_allclose(t_hat[mask], t[mask], atol=1e-9)
    np.testing.assert_allclose(out[mask], j[mask], atol=1e-9)
    # raw data is far from J: the check is not vacuous
    assert np.abs(images[mask] - j[mask]).max() > 0.05
    with pytest.raises(ValueError, match="p_scat"):
        Me.schechner_karpel(_sk_scene(p=0.0)[0], ~mask)


def test_dark_channel_prior_recovers_a_constant_haze():
    h, w = 60, 80
    rng = np.random.default_rng(1)
    a = np.array([0.8, 0.7, 0.6, 0.7])
    j = rng.uniform(0.1, 0.6, (h, w, 4))
    j[::4, ::4, 2] = 0.0  # the dark channel prior holds: a dark pixel in every patch
    j[:6] = a             # a veil-only region (sky) gives A
    t = 0.6
    images = j * t + a * (1 - t)
    out, t_hat, a_hat = Me.dark_channel_prior(images, patch_px=9, omega=1.0, guided_radius_px=2, return_maps=True)
    np.testing.assert_allclose(a_hat, a, atol=1e-12)
    inner = (slice(30, h - 8), slice(8, w - 8))
    np.testing.assert_allclose(t_hat[inner], t, atol=1e-6)
    np.testing.assert_allclose(out[inner], j[inner], atol=1e-5)


def test_retinex_keeps_polarization_and_range():
    images, *_ = _sk_scene(seed=3)
    out = Me.multiscale_retinex(images)
    s_in, s_out = polar.stokes_from_images(images), polar.stokes_from_images(out)
    mean = out.mean(axis=-1)
    assert mean.min() >= 0 and mean.max() <= 1.0 + 1e-12  # the stretched intensity; angles share its gain
    lit = mean > 1e-6  # (pixels stretched to black have no polarization left)
    assert lit.mean() > 0.9
    np.testing.assert_allclose(polar.dolp(s_out)[lit], polar.dolp(s_in)[lit], atol=1e-9)
    assert not np.allclose(out, images)


def test_load_method_kinds_and_bad_names():
    from simscatter.config import SpecError
    assert Me.load_method("dcp").kind == "builtin"
    assert Me.load_method("numpy:asarray").kind == "python"
    assert Me.load_method("cp {input} {output}").kind == "shell"
    for bad in ("nosuch", "nosuchmodule_xyz:f", "numpy:nosuchfn", "cat {input}"):
        with pytest.raises(SpecError):
            Me.load_method(bad)


# ------------------------------------------------------------------------------------------ SfP


def test_rho_d_matches_atkinson_hancock_and_inverts():
    # n = 1.5 in air at zenith 30/60/70/80 deg: Atkinson & Hancock 2006, Eq. 3 evaluated by hand
    got = priors.rho_diffuse(np.radians([30, 60, 70, 80]), 1.5)
    np.testing.assert_allclose(got, [0.017, 0.096, 0.155, 0.25], atol=0.004)
    th = np.radians(np.linspace(1, 89, 89))
    n_water = 1.52 / 1.3347
    np.testing.assert_allclose(priors.zenith_from_dop(priors.rho_diffuse(th, n_water), n_water), th, atol=1e-4)
    ratio = priors.rho_diffuse(np.radians(60), n_water) / priors.rho_diffuse(np.radians(60), 1.52)
    assert 1 / 7 < ratio < 1 / 3  # "~5x weaker" underwater


def _hemisphere(h=41, w=41, n_rel=1.2):
    """Polarization images of a diffuse hemisphere: DoP = rho_d(zenith), AoP = azimuth (mod 180)."""
    yy, xx = np.mgrid[0:h, 0:w]
    r = 0.45 * min(h, w)
    x, y = (xx - (w - 1) / 2) / r, -(yy - (h - 1) / 2) / r
    mask = x * x + y * y < 0.95 ** 2
    z = np.sqrt(np.clip(1 - x * x - y * y, 0, 1))
    n = np.where(mask[..., None], np.stack([x, y, z], axis=-1), 0.0)
    theta, az = np.arccos(np.clip(z, -1, 1)), np.arctan2(y, x)
    rho = priors.rho_diffuse(theta, n_rel)
    s0 = 0.5 * np.ones((h, w))
    s = np.stack([s0, s0 * rho * np.cos(2 * az), s0 * rho * np.sin(2 * az)], axis=-1)
    return polar.four_angles(s), n, mask


def test_sfp_recovers_a_hemisphere_and_resolves_the_ambiguity_outwards():
    images, n_true, mask = _hemisphere()
    n = sfp.normals_from_polarization(images, mask, 1.2)
    err = M.angular_error_deg(n, n_true)[mask]
    assert err.mean() < 0.5
    # the ambiguity the other way round would be badly wrong: the check is not vacuous
    flipped = n * np.array([-1, -1, 1])
    assert M.angular_error_deg(flipped, n_true)[mask].mean() > 30
    assert priors.relative_ior({"material": {"ior": 1.52}, "scene": {"tank": {"water_ior": 1.3347}}}) == pytest.approx(1.1388, abs=1e-4)


# ------------------------------------------------------------------------------------------ evaluate


def _write_dataset(root, with_truth=True, h=27, w=32):
    """Two doses (k = 1, 2) + the clean sample of a synthetic diffuse hemisphere in the layout."""
    matdir = root / "MuS-Polar3D_Mat"
    matdir.mkdir(parents=True)
    clean, n_true, mask = _hemisphere(h, w)
    clean = clean * 0.8
    enc = np.where(mask[..., None], np.round((n_true + 1) / 2 * 255), 0).astype(np.uint8)
    b_inf = polar.four_angles(np.array([0.5, 0.1, 0.05]))
    for k, t_obj in ((0, 1.0), (1, 0.7), (2, 0.4)):
        t = np.where(mask, t_obj, 0.0)
        b = b_inf * (1 - t)[..., None]
        images = clean * t[..., None] + b
        name = f"Hemi_front_{k}"
        scipy.io.savemat(matdir / f"{name}.mat", {"images": images.astype(np.float32),
                                                   "CleanWater": clean.astype(np.float32), "mask": mask,
                                                   "I_Normal_gt": enc, "enhanced_images": images.astype(np.float32)})
        if with_truth:
            write_truth(root, name, TruthMaps(t=t.astype(np.float32), t_clean=np.ones((h, w), np.float32),
                                              B=b.astype(np.float32), mask=mask))
    return root


def raises(images):
    raise RuntimeError("boom")


def wrong_shape(images, meta):
    return images[..., :3]


def nans(images, meta):
    out = np.array(images)
    out[0, 0, 0] = np.nan
    return out


def _rows(csv_path):
    import csv
    with open(csv_path) as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_evaluate_reports_failures_per_sample_and_goes_on(tmp_path, cli):
    ds = _write_dataset(tmp_path / "ds")
    ok_cmd = f'{sys.executable} -c "import numpy, sys; numpy.save(sys.argv[2], numpy.load(sys.argv[1]))" {{input}} {{output}}'
    args = ["evaluate", "--dataset", str(ds), "--out", str(tmp_path / "rep"), "--method", "identity",
            "--method", "oracle", "--method", "schechner_karpel", "--method", "test_descatter:raises",
            "--method", "test_descatter:wrong_shape", "--method", "test_descatter:nans",
            "--method", "false {input} {output}", "--method", ok_cmd]
    r = cli(args)
    assert r.exit_code == 0, r.output
    rows = _rows(tmp_path / "rep" / "image_metrics.csv")
    by = {(x["name"], x["method"]): x for x in rows}
    assert {x["name"] for x in rows} == {"Hemi_front_1", "Hemi_front_2"}  # k = 0 is the reference
    for name in ("Hemi_front_1", "Hemi_front_2"):
        assert by[(name, "test_descatter:raises")]["status"] == "failed"
        assert "boom" in by[(name, "test_descatter:raises")]["message"]
        assert "shape" in by[(name, "test_descatter:wrong_shape")]["message"]
        assert "non-finite" in by[(name, "test_descatter:nans")]["message"]
        assert "status 1" in by[(name, "false {input} {output}")]["message"]
        assert by[(name, ok_cmd)]["psnr_mask_db"] == by[(name, "identity")]["psnr_mask_db"]
        # the oracle with the exact truth restores CleanWater in the mask; SK (B_inf from the
        # background, t = 0 there) nearly: the object's own diffuse polarization breaks its assumption
        raw = float(by[(name, "identity")]["psnr_mask_db"])
        assert float(by[(name, "oracle")]["psnr_mask_db"]) > max(60, raw + 20)
        assert float(by[(name, "schechner_karpel")]["psnr_mask_db"]) > raw + 10
    assert float(by[("Hemi_front_2", "identity")]["psnr_mask_db"]) < float(by[("Hemi_front_1", "identity")]["psnr_mask_db"])
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "## Failures" in report and "boom" in report and report.count("| failed |") >= 4
    nrows = _rows(tmp_path / "rep" / "normal_metrics.csv")
    sfp_raw = [x for x in nrows if x["input"] == "identity" and x["status"] == "ok"]
    assert len(sfp_raw) == 2
    assert all(x["status"] == "skipped" for x in nrows if x["input"] == "test_descatter:raises")
    for f in ("metrics_vs_dose.png", "normal_mae_vs_dose.png", "heatmaps/Hemi_front_2.png", "image_per_dose.csv"):
        assert (tmp_path / "rep" / f).is_file()
    for row in rows + nrows:  # never NaN/Inf: a metric is a finite number or empty (not evaluated)
        for key in M.IMAGE_KEYS + M.NORMAL_KEYS:
            if row.get(key):
                assert np.isfinite(float(row[key]))


@pytest.mark.slow
def test_evaluate_is_byte_identical_and_oracle_skipped_without_truth(tmp_path, cli):
    ds = _write_dataset(tmp_path / "ds", with_truth=False)
    outs = []
    for i in range(2):
        r = cli(["evaluate", "--dataset", str(ds), "--out", str(tmp_path / f"r{i}"),
                 "--method", "identity", "--method", "oracle", "--method", "dcp"])
        assert r.exit_code == 0, r.output
        outs.append({p.relative_to(tmp_path / f"r{i}"): p.read_bytes() for p in sorted((tmp_path / f"r{i}").rglob("*")) if p.is_file()})
    assert outs[0].keys() == outs[1].keys() and len(outs[0]) >= 8
    assert all(outs[0][k] == outs[1][k] for k in outs[0])
    report = outs[0][next(k for k in outs[0] if k.name == "report.md")].decode()
    assert "oracle: skipped on 2 of 2 samples" in report and "| Oracle | skipped |" in report


@pytest.mark.slow
def test_enhance_fills_enhanced_images(tmp_path, cli):
    ds = _write_dataset(tmp_path / "ds")
    r = cli(["evaluate", "--dataset", str(ds), "--out", str(tmp_path / "rep"),
             "--method", "identity", "--method", "schechner_karpel", "--normals", "none",
             "--enhance", "schechner_karpel"])
    assert r.exit_code == 0, r.output
    m = scipy.io.loadmat(ds / "MuS-Polar3D_Mat" / "Hemi_front_2.mat")
    mask = m["mask"].astype(bool)
    assert np.abs(m["enhanced_images"] - m["images"])[mask].max() > 0.05
    sk = Me._schechner_karpel_method(m["images"], {"mask": mask})
    np.testing.assert_allclose(m["enhanced_images"], np.clip(sk, 0, 1), atol=1e-6)
    assert m["I_Normal_gt"].dtype == np.uint8


@pytest.mark.parametrize("args, msg", [
    (["--dataset", "{tmp}/missing"], "no MuS-Polar3D_Mat"),
    (["--dataset", "{ds}", "--method", "nosuchmethod"], "unknown method"),
    (["--dataset", "{ds}", "--method", "identity", "--enhance", "dcp"], "--enhance"),
    (["--dataset", "{ds}", "--normals", "nosuchpredictor"], "unknown method"),
])
def test_bad_input_is_exit_2_and_writes_nothing(tmp_path, args, msg, cli):
    ds = _write_dataset(tmp_path / "ds")
    out = tmp_path / "rep"
    args = [a.format(tmp=tmp_path, ds=ds) for a in args]
    r = cli(["evaluate", *args, "--out", str(out)])
    assert r.exit_code == 2
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("simscatter: error:") and msg in lines[0]
    assert not out.exists()


def test_truth_file_round_trip_is_deterministic(tmp_path):
    rng = np.random.default_rng(2)
    maps = TruthMaps(t=rng.uniform(0, 1, (5, 6)).astype(np.float32), t_clean=np.ones((5, 6), np.float32),
                     B=rng.uniform(0, 1, (5, 6, 4)).astype(np.float32), mask=rng.uniform(size=(5, 6)) > 0.5)
    assert truth_bytes(maps) == truth_bytes(maps)
    p = write_truth(tmp_path, "X_front_1", maps)
    back = read_truth(p)
    np.testing.assert_array_equal(back.B, maps.B)
    np.testing.assert_array_equal(back.mask, maps.mask)
    bad = TruthMaps(t=maps.t * np.nan, t_clean=maps.t_clean, B=maps.B, mask=maps.mask)
    with pytest.raises(ValueError, match="non-finite"):
        write_truth(tmp_path, "X_front_2", bad)
    assert not (tmp_path / "MuS-Polar3D_Truth" / "X_front_2.npz").exists()
    assert json.dumps(sorted(p.name for p in (tmp_path / "MuS-Polar3D_Truth").iterdir())) == '["X_front_1.npz"]'
    assert back.t_object is None  # written without it: the oracle falls back to the direct t
    full = TruthMaps(maps.t, maps.t_clean, maps.B, maps.mask, t_object=np.full((5, 6), 0.5, np.float32))
    np.testing.assert_array_equal(read_truth(write_truth(tmp_path, "X_front_3", full)).t_object, full.t_object)


def test_oracle_inverts_the_image_model_with_the_object_transmission():
    from simscatter.descatter.methods import oracle_restore
    rng = np.random.default_rng(4)
    J = rng.uniform(0.2, 0.6, (5, 6, 4))
    B = rng.uniform(0.0, 0.2, (5, 6, 4))
    t_obj = rng.uniform(0.4, 0.9, (5, 6))
    mask = np.ones((5, 6), bool)
    maps = TruthMaps(t=(0.7 * t_obj).astype(np.float32), t_clean=np.ones((5, 6), np.float32),
                     B=B.astype(np.float32), mask=mask, t_object=t_obj.astype(np.float32))
    I = J * t_obj[..., None] + B
    np.testing.assert_allclose(oracle_restore(I, maps, mask), J, atol=1e-6)
    direct = TruthMaps(maps.t, maps.t_clean, maps.B, mask)  # dividing by the direct t over-brightens
    assert np.all(oracle_restore(I, direct, mask) > J)


def test_evaluate_names_corrupt_samples_exits_1_without_library_warnings(tmp_path):
    """Corrupt samples (sidecar not JSON, sidecar not an object, mask of another shape, NaN in
    CleanWater): exit 1, each named with its reason on stderr, no matplotlib warning, no NaN."""
    import subprocess
    ds = _write_dataset(tmp_path / "ds", with_truth=False)
    mat = ds / "MuS-Polar3D_Mat"
    good = scipy.io.loadmat(mat / "Hemi_front_1.mat")
    arrays = {k: v for k, v in good.items() if not k.startswith("__")}
    nan_clean = arrays["CleanWater"].copy()
    nan_clean[2, 3, 0] = np.nan
    for k, change in ((1, {}), (2, {}), (3, {"mask": arrays["mask"][:-2]}), (4, {"CleanWater": nan_clean})):
        scipy.io.savemat(mat / f"Hemi_front_{k}.mat", dict(arrays, **change))
    (mat / "Hemi_front_1.json").write_text("{not json")
    (mat / "Hemi_front_2.json").write_text("[1, 2]")
    for k in (3, 4):
        (mat / f"Hemi_front_{k}.json").unlink(missing_ok=True)
    out = tmp_path / "rep"
    r = subprocess.run([sys.executable, "-m", "simscatter.cli", "evaluate", "--dataset", str(ds), "--out", str(out),
                        "--method", "identity", "--normals", "sfp", "--heatmaps", "0"],
                       capture_output=True, text=True, env=dict(os.environ, PYTHONWARNINGS="default"))
    assert r.returncode == 1, r.stderr
    for k, why in ((1, "not readable JSON"), (2, "not a sample sidecar"), (3, "do not match"), (4, "non-finite")):
        assert any(ln.startswith(f"simscatter: Hemi_front_{k} could not be evaluated") and why in ln
                   for ln in r.stderr.splitlines()), r.stderr
    assert "Warning" not in r.stderr, r.stderr
    for f in ("image_metrics.csv", "image_per_dose.csv", "report.md"):
        assert not re.search(r"\b(nan|inf)\b", (out / f).read_text()), f  # as Python prints them
