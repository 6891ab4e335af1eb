"""Stocks and the diluted medium: Michels fits, Mie route, milk, dilution, Beer-Lambert, bad input."""
import math

import numpy as np
import pytest

from simscatter import optics
from simscatter.optics import emulsion

WL3 = np.array([450.0, 550.0, 650.0])
V = 36000.0


def test_stock_names():
    assert set(optics.STOCK_NAMES) == {"intralipid10", "intralipid20", "intralipid30", "whole_milk", "lowfat_milk"}
    for n in optics.STOCK_NAMES:
        assert optics.stock(n).name == n
    with pytest.raises(ValueError, match="unknown stock 'ketchup'"):
        optics.stock("ketchup")


def test_michels_table4_intralipid20_reproduced():
    # Michels et al. 2008 Table 4 fit, Intralipid 20 %: mu_s = 169/105/70 mm^-1, g = 0.78/0.72/0.65
    so = optics.stock_optics("intralipid20", WL3, angle_deg=[0.0, 90.0, 180.0])
    assert so.route == "fit"
    np.testing.assert_allclose(so.sigma_s_per_m / 1e3, [169.0, 105.0, 70.0], rtol=0.01)
    np.testing.assert_allclose(so.g_fit, [0.78, 0.72, 0.65], atol=0.006)


@pytest.mark.parametrize("name,a,b", [("intralipid10", 4.857e8, 2.644), ("intralipid20", 3.873e8, 2.397),
                                      ("intralipid30", 2.645e8, 2.199)])
def test_michels_power_law_in_per_m(name, a, b):
    fit = optics.stock(name).fit
    np.testing.assert_allclose(fit.sigma_s_per_m(WL3), 1e3 * a * WL3 ** -b, rtol=1e-12)


def _mie_vs_fit(name):
    fit = optics.stock_optics(name, WL3, [0.0, 90.0, 180.0], route="fit")
    m = optics.stock_optics(name, WL3, [0.0, 90.0, 180.0], route="mie")
    return m.sigma_s_per_m / fit.sigma_s_per_m - 1, m.g - fit.g_fit


@pytest.mark.parametrize("name", ["intralipid20", "intralipid30"])
def test_mie_route_within_10pct_of_michels_fit(name):
    dev, dg = _mie_vs_fit(name)
    assert np.all(np.abs(dev) <= 0.10), dev
    assert np.all(np.abs(dg) <= 0.01), dg


def test_intralipid10_mie_route_deviation_reported():
    # the 2-parameter log-normal cannot match the steep Intralipid 10 % slope (b = 2.644) and its
    # magnitude at the composition volume fraction: 11-17 % high at 450-550 nm; g within 0.015
    dev, dg = _mie_vs_fit("intralipid10")
    assert np.all(np.abs(dev) <= 0.20), dev
    assert np.all(np.abs(dg) <= 0.015), dg


@pytest.mark.parametrize("name,ref,g_ref", [("whole_milk", [75.0, 52.0, 38.0], 0.91),
                                            ("lowfat_milk", [33.0, 23.0, 16.0], 0.89)])
def test_milk_against_frisvad_inputs(name, ref, g_ref):
    # [C]: Lorenz-Mie with Frisvad et al. 2007 inputs
    so = optics.stock_optics(name, WL3, [0.0, 90.0, 180.0])
    assert so.route == "mie"
    np.testing.assert_allclose(so.sigma_s_per_m / 1e3, ref, rtol=0.10)
    assert so.g[1] == pytest.approx(g_ref, abs=0.025)


@pytest.mark.parametrize("name,ref,tol", [("intralipid20", [0.97, 0.66, 0.16], 0.02),
                                          ("whole_milk", [0.88, 0.69, 0.19], 0.035)])
def test_single_scattering_dop(name, ref, tol):
    so = optics.stock_optics(name, [550.0])
    dop = so.single_scatter_dolp([90.0, 120.0, 150.0])[0]
    np.testing.assert_allclose(dop, ref, atol=tol)


def test_zero_dose_is_clear_water():
    mo = optics.medium_optics("whole_milk", 0.0, V, WL3)
    assert np.all(mo.sigma_s_per_m == 0) and mo.volume_fraction == 0
    np.testing.assert_allclose(mo.sigma_a_per_m, optics.water_absorption_per_m(WL3))
    np.testing.assert_array_equal(mo.albedo, 0.0)
    for f in ("sigma_t_per_m", "g", "s11", "s12", "s33", "s34", "albedo"):
        assert np.all(np.isfinite(getattr(mo, f))), f


def test_shapes_readonly_and_normalisation():
    wl = np.arange(400.0, 701.0, 50.0)
    mo = optics.medium_optics("intralipid20", 30.0, V, wl)
    assert mo.s11.shape == mo.s12.shape == mo.s33.shape == mo.s34.shape == (wl.size, 181)
    assert mo.angle_deg.shape == (181,)
    with pytest.raises(ValueError):
        mo.sigma_s_per_m[0] = 0.0
    # analytic normalisation; on a 1 deg grid the trapezoid integral is within 1 %
    np.testing.assert_allclose(mo.phase_integral(), 1.0, atol=0.01)
    fine = optics.medium_optics("intralipid20", 30.0, V, [550.0], np.linspace(0, 180, 1801))
    assert fine.phase_integral()[0] == pytest.approx(1.0, abs=1e-3)
    assert np.all(mo.s11 > 0) and np.all(np.abs(mo.s12) <= mo.s11 * (1 + 1e-9))


def test_dilution_and_linearity():
    s = optics.stock("intralipid20")
    a = optics.medium_optics(s, 1.0, V, WL3)
    b = optics.medium_optics(s, 2.0, V, WL3)
    # sigma_s proportional to dose / (dose + water): linear in the dilute limit
    np.testing.assert_allclose(b.sigma_s_per_m / a.sigma_s_per_m, 2.0 * (1 + V) / (2 + V), rtol=1e-12)
    np.testing.assert_allclose(b.sigma_s_per_m / a.sigma_s_per_m, 2.0, rtol=1e-4)
    assert a.volume_fraction == pytest.approx(1.0 / (1.0 + V) * s.volume_fraction)
    c = optics.medium_optics(s, 1.0, V, WL3, concentration_scale=0.5)
    np.testing.assert_allclose(c.sigma_s_per_m, 0.5 * a.sigma_s_per_m)
    # Mie route (milk) is linear too
    m1 = optics.medium_optics("whole_milk", 1.0, V, WL3, [0.0, 90.0, 180.0])
    m3 = optics.medium_optics("whole_milk", 3.0, V, WL3, [0.0, 90.0, 180.0])
    np.testing.assert_allclose(m3.sigma_s_per_m / m1.sigma_s_per_m, 3.0, rtol=1e-3)


def test_beer_lambert_consistency():
    mo = optics.medium_optics("intralipid20", 40.0, V, WL3, concentration_scale=0.115)
    np.testing.assert_allclose(mo.sigma_t_per_m, mo.sigma_s_per_m + mo.sigma_a_per_m)
    np.testing.assert_allclose(mo.albedo, mo.sigma_s_per_m / mo.sigma_t_per_m)
    L1, L2 = 0.06, 0.09
    np.testing.assert_allclose(mo.transmittance(L1 + L2), mo.transmittance(L1) * mo.transmittance(L2))
    np.testing.assert_allclose(mo.optical_depth(0.15), mo.sigma_t_per_m * 0.15)
    np.testing.assert_allclose(-np.log(mo.transmittance(0.1)) / 0.1, mo.sigma_t_per_m)


@pytest.mark.parametrize("kwargs,match", [
    (dict(dose_ml=-1.0), "dose_ml"),
    (dict(dose_ml=40000.0), "dose_ml"),
    (dict(dose_ml=math.nan), "dose_ml"),
    (dict(water_volume_ml=0.0), "water_volume_ml"),
    (dict(water_volume_ml=math.inf), "water_volume_ml"),
    (dict(wavelength_nm=[350.0]), "wavelength_nm"),
    (dict(wavelength_nm=[np.nan]), "wavelength_nm"),
    (dict(angle_deg=[0.0, 200.0]), "angle_deg"),
    (dict(concentration_scale=-0.1), "concentration_scale"),
    (dict(concentration_scale=math.nan), "concentration_scale"),
    (dict(stock="nope"), "unknown stock"),
    (dict(stock=3), "stock must be"),
])
def test_bad_input_raises(kwargs, match):
    args = dict(stock="intralipid20", dose_ml=10.0, water_volume_ml=V, wavelength_nm=WL3, angle_deg=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        optics.medium_optics(**args)


def test_route_fit_without_fit_raises():
    with pytest.raises(ValueError, match="no empirical fit"):
        optics.medium_optics("whole_milk", 1.0, V, WL3, route="fit")


IL20_TOML = """
name = "il20_copy"
description = "Intralipid-20-like, Mie only"
host_index_offset = 0.0
[[component]]
name = "oil"
volume_fraction = {phi}
distribution = {{ kind = "lognormal", median_diameter_um = 0.27, geometric_sd = 1.55, weighting = "volume" }}
index = {{ model = "cauchy", A = 1.4569, B_nm2 = 5760.0 }}
"""


def test_user_toml_stock_matches_builtin_mie(tmp_path):
    phi = optics.stock("intralipid20").volume_fraction
    p = tmp_path / "il.toml"
    p.write_text(IL20_TOML.format(phi=phi))
    user = optics.load_stock(p)
    assert user.name == "il20_copy" and user.fit is None
    a = optics.medium_optics(user, 10.0, V, WL3, [0.0, 90.0, 180.0])
    b = optics.medium_optics("intralipid20", 10.0, V, WL3, [0.0, 90.0, 180.0], route="mie")
    np.testing.assert_allclose(a.sigma_s_per_m, b.sigma_s_per_m, rtol=1e-12)
    np.testing.assert_allclose(a.s11, b.s11, rtol=1e-12)


def test_user_toml_tabulated_and_table_index(tmp_path):
    p = tmp_path / "beads.toml"
    p.write_text("""
name = "beads"
[[component]]
volume_fraction = 0.01
distribution = { kind = "tabulated", diameter_um = [0.5, 1.0], weight = [4, 1], weighting = "number" }
index = { model = "table", wavelength_nm = [380.0, 900.0], n = [1.60, 1.57], k = [0.0, 0.001] }
[fit]
a = 1.0e7
b = 2.0
y0 = 0.9
s = 1.0e-4
""")
    s = optics.load_stock(p)
    mo = optics.medium_optics(s, 5.0, 1000.0, WL3, [0.0, 90.0, 180.0], route="mie")
    assert np.all(mo.sigma_s_per_m > 0)
    assert np.all(mo.sigma_a_per_m > optics.water_absorption_per_m(WL3) * (1 - mo.volume_fraction))  # k > 0
    assert optics.medium_optics(s, 5.0, 1000.0, WL3, [0.0, 90.0, 180.0]).route == "fit"


@pytest.mark.parametrize("text,match", [
    ("name = 'x'\n", "component"),
    ("name = 'x'\nbogus = 1\n", "unknown keys"),
    ("name = \n", "not valid TOML"),
    ("name='x'\n[[component]]\nvolume_fraction=0.1\nindex={model='constant', n=1.5}\n", "distribution"),
    ("name='x'\n[[component]]\nvolume_fraction=0.1\ndistribution={kind='cubic'}\nindex={model='constant', n=1.5}\n",
     "distribution kind"),
    ("name='x'\n[[component]]\nvolume_fraction=2.0\ndistribution={kind='frisvad', r_vs_um=0.4, c_s=0.3}\n"
     "index={model='constant', n=1.5}\n", "volume_fraction"),
    ("name='x'\n[[component]]\nvolume_fraction=0.1\ndistribution={kind='frisvad', r_vs_um=0.4, c_s=0.3}\n"
     "index={model='constant', n=0.5}\n", "n = 0.5"),
])
def test_bad_toml_raises(tmp_path, text, match):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ValueError, match=match):
        optics.load_stock(p)
    with pytest.raises(ValueError, match="does not exist"):
        optics.load_stock(tmp_path / "missing.toml")


def test_stock_is_hashable_and_to_dict():
    s = optics.stock("intralipid20")
    assert hash(s) == hash(emulsion.builtin_stocks()["intralipid20"])
    d = optics.medium_optics(s, 20.0, V, WL3).to_dict()
    assert d["stock"] == "intralipid20" and len(d["sigma_s_per_m"]) == 3 and d["route"] == "fit"


def test_example_stock_template_loads():
    from pathlib import Path

    p = Path(emulsion.__file__).with_name("data") / "example_stock.toml"
    s = optics.load_stock(p)
    mo = optics.medium_optics(s, 1.0, 1000.0, WL3, [0.0, 90.0, 180.0])
    assert mo.route == "mie" and np.all(mo.sigma_s_per_m > 0) and np.all(np.isfinite(mo.s11))
    # Ma et al. 2003 Cauchy fit: n(589 nm) = 1.584 (handbook n_D of polystyrene ~1.59)
    assert s.components[0].index.complex([589.0])[0].real == pytest.approx(1.5843, abs=1e-3)
