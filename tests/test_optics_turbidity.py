"""Nephelometer model, calibration, NTU CSV, default curve."""
import numpy as np
import pytest

from simscatter import optics
from simscatter.optics import turbidity

V = 36000.0


def test_formazin_constant_stated_and_cited():
    assert optics.FORMAZIN_BETA90_PER_NTU == pytest.approx(4.2e-3)
    doc = optics.ntu.__doc__
    assert "4.2e-3" in doc and "Kirk" in doc and "ISO 7027" in doc
    assert optics.NEPHELOMETER_WAVELENGTH_NM == 860.0


def test_ntu_zero_dose_and_base():
    assert optics.ntu("intralipid20", 0.0, V) == 0.0
    assert optics.ntu("intralipid20", 0.0, V, base_ntu=0.3) == pytest.approx(0.3)


@pytest.mark.parametrize("name", ["intralipid20", "whole_milk"])
def test_ntu_linear_in_dose_at_low_concentration(name):
    n1 = optics.ntu(name, 0.1, V)
    n10 = optics.ntu(name, 1.0, V)
    assert n10 / n1 == pytest.approx(10.0, rel=1e-3)
    assert optics.ntu(name, 1.0, V, concentration_scale=2.0) == pytest.approx(2 * n10, rel=1e-12)


def test_ntu_matches_beta90_definition():
    s = optics.stock("intralipid20")
    mo = optics.medium_optics(s, 10.0, V, [860.0], [90.0])
    beta = mo.sigma_s_per_m[0] * mo.s11[0, 0]
    # 90 +- 2.5 deg average is within 0.5 % of beta(90)
    assert optics.ntu(s, 10.0, V) == pytest.approx(beta / optics.FORMAZIN_BETA90_PER_NTU, rel=5e-3)
    # Intralipid: sigma_s(550) / beta(90, 860) ~ 94 sr [C] (Michels et al. 2008 mu_s with the Mie phase function)
    s550 = optics.medium_optics(s, 10.0, V, [550.0], [90.0]).sigma_s_per_m[0]
    assert 70 < s550 / beta < 120


def test_calibration_recovers_scale_and_offset():
    rng = np.random.default_rng(7)
    doses = np.arange(0.0, 61.0, 10.0)
    u = np.array([optics.ntu("intralipid20", d, V) for d in doses])
    true_scale, true_base = 0.3, 0.45
    meas = true_scale * u + true_base + rng.normal(0, 0.02, doses.size)
    res = optics.calibrate("intralipid20", V, doses, meas)
    assert res.concentration_scale == pytest.approx(true_scale, rel=0.01)
    assert res.base_ntu == pytest.approx(true_base, abs=0.05)
    assert res.r_squared > 0.9999
    assert res.residuals_ntu.shape == doses.shape
    np.testing.assert_allclose(res.ntu_fitted + res.residuals_ntu, meas)
    rep = res.report()
    assert "concentration_scale" in rep and "R^2" in rep
    # exact synthetic data -> exact recovery
    exact = optics.calibrate("intralipid20", V, doses, 0.2 * u + 1.0)
    assert exact.concentration_scale == pytest.approx(0.2, rel=1e-9)
    assert exact.base_ntu == pytest.approx(1.0, rel=1e-9)
    assert exact.r_squared == pytest.approx(1.0, abs=1e-12)


def test_calibration_without_offset_and_small_negative_offset():
    doses = np.array([10.0, 20.0, 40.0])
    u = np.array([optics.ntu("whole_milk", d, V) for d in doses])
    r = optics.calibrate("whole_milk", V, doses, 1.5 * u, fit_offset=False)
    assert r.concentration_scale == pytest.approx(1.5) and not r.offset_fitted and r.base_ntu == 0.0
    # a slightly negative offset (within noise) is refitted at 0
    noisy = 1.5 * u + np.array([-0.05, 0.04, -0.02]) - 0.01
    r2 = optics.calibrate("whole_milk", V, doses, noisy)
    assert r2.base_ntu >= 0.0 and r2.concentration_scale > 0


@pytest.mark.parametrize("doses,meas,match", [
    ([10.0], [5.0], "parameter"),
    ([0.0, 10.0, 20.0], [30.0, 20.0, 10.0], "not physical"),
    ([0.0, 10.0, np.nan], [0.0, 5.0, 10.0], "NaN"),
    ([0.0, 10.0, 20.0], [0.0, np.nan, 10.0], "NaN"),
    ([10.0, 10.0, 10.0], [5.0, 5.1, 4.9], "cannot be separated"),
    ([0.0, 10.0], [-1.0, 5.0], "negative"),
    ([0.0, 10.0, 20.0], [0.0, 5.0], "equal length"),
    ([-10.0, 10.0], [0.0, 5.0], "dose_ml"),
    ([0.0, 1e6], [0.0, 5.0], "dose_ml"),
    ([0.0, 0.0], [0.1, 0.1], "cannot be separated"),
])
def test_calibration_refuses_nonphysical(doses, meas, match):
    with pytest.raises(ValueError, match=match):
        optics.calibrate("intralipid20", V, doses, meas)


def test_calibration_refuses_significantly_negative_offset():
    doses = np.arange(0.0, 61.0, 10.0)
    u = np.array([optics.ntu("intralipid20", d, V) for d in doses])
    with pytest.raises(ValueError, match="significantly negative"):
        optics.calibrate("intralipid20", V, doses, np.clip(0.3 * u - 3.0, 0, None) + 1e-3 * doses)


def test_load_ntu_csv(tmp_path):
    p = tmp_path / "ntu.csv"
    p.write_text("# rig 1\ndose_ml,ntu\n0,0.2\n10, 9.5\n\n20,18.9\n")
    d, n = optics.load_ntu_csv(p)
    np.testing.assert_allclose(d, [0, 10, 20])
    np.testing.assert_allclose(n, [0.2, 9.5, 18.9])


@pytest.mark.parametrize("text,match", [
    ("", "empty"),
    ("dose,turbidity\n0,1\n", "header"),
    ("dose_ml,ntu\n", "no data rows"),
    ("dose_ml,ntu\n0,1,2\n", "line 2"),
    ("dose_ml,ntu\n0,abc\n", "non-numeric"),
    ("dose_ml,ntu\n0,nan\n", "NaN"),
    ("dose_ml,ntu\n-5,1\n", "negative"),
])
def test_load_ntu_csv_bad(tmp_path, text, match):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        optics.load_ntu_csv(p)
    with pytest.raises(ValueError, match="does not exist"):
        optics.load_ntu_csv(tmp_path / "nope.csv")


def test_default_curve(default_scene):
    c = optics.default_turbidity_curve()
    np.testing.assert_array_equal(c.dose_ml, [0, 10, 20, 30, 40, 50, 60])
    assert c.stock_name == "intralipid20" and c.water_volume_ml == 36000.0
    assert c.ntu[0] == 0.0 and np.all(np.diff(c.ntu) > 0)
    assert "unpublished" in c.provenance
    doc = optics.default_turbidity_curve.__doc__
    assert "36000" in doc and "intralipid20" in doc and "0.04" in doc
    mo = optics.medium_optics(c.stock_name, 60.0, c.water_volume_ml, [550.0], concentration_scale=c.concentration_scale)
    assert mo.sigma_t_per_m[0] == pytest.approx(7.0, rel=0.02)
    # one rig: the curve is the default scene's
    from simscatter.config import load_scene
    spec = load_scene(default_scene)
    assert (c.concentration_scale, c.water_volume_ml, c.stock_name) == (
        spec.medium.concentration_scale, spec.water_volume_ml, spec.medium.stock)
    # calibrating on the default curve gives its own scale back
    r = optics.calibrate(c.stock_name, c.water_volume_ml, c.dose_ml, c.ntu)
    assert r.concentration_scale == pytest.approx(c.concentration_scale, rel=1e-9)
    # a different tank volume is a parameter
    c2 = optics.default_turbidity_curve(water_volume_ml=18000.0)
    assert c2.ntu[-1] == pytest.approx(2 * c.ntu[-1], rel=0.01)


def test_nephelometer_bad_geometry():
    with pytest.raises(ValueError, match="half_angle_deg"):
        turbidity.beta90_per_m_sr("intralipid20", 1.0, V, half_angle_deg=90.0)
    with pytest.raises(ValueError, match="base_ntu"):
        optics.ntu("intralipid20", 1.0, V, base_ntu=-1.0)
