"""The validation suite: Beer-Lambert (short), Malus' law, the validate command's report and bad input."""
import numpy as np
import pytest


@pytest.fixture(scope="module")
def rig(default_scene):
    from simscatter.config import load_scene
    return load_scene(default_scene)


@pytest.mark.slow
def test_beer_lambert_within_one_percent(variant, rig):
    """Unscattered light through 0.3 m of water at optical depths 0.1, 1 and 3 (flat c): within 1% of
    exp(-c d), and the Monte Carlo error small enough for that to mean something."""
    from simscatter import validate as V
    st = V.Settings(bl_width_px=8, bl_height_px=7, bl_spp=4096, bl_seeds=2)
    rows = V.beer_lambert(rig, st, taus=(0.1, 1.0, 3.0))
    for r in rows:
        assert np.exp(-1.03 * r.tau_550) <= r.expected <= np.exp(-r.tau_550)   # d = 0.300-0.309 m
        assert abs(r.rel_err) < 0.01, r
        assert r.rel_se < 0.004, r
    # not vacuous: a 5% error in c would be seen at tau = 3
    r3 = rows[-1]
    assert abs(r3.rendered - r3.expected * np.exp(-0.05 * 3.0)) > 5 * r3.rel_se * r3.expected


@pytest.mark.slow
def test_schechner_karpel_b_inf_is_biased_by_the_finite_tank(variant, rig):
    """SK takes object-free pixels as B_inf; through a tank of finite depth they show B_inf (1 - t_bg),
    so the estimate is low by about that factor, most at low dose (clear water, t_bg near 1)."""
    from simscatter import validate as V
    low, high = (V.schechner_karpel_check(rig, d, V.QUICK) for d in (10.0, 60.0))
    for r in (low, high):
        assert abs(r["b_inf_ratio"] - (1.0 - r["t_bg_mean"])) < 0.12, r
        assert 0.0 < r["t_true_mean"] < r["t_object_mean"] <= 1.05 and 0.05 < r["p_scat_est"] < 0.5
    assert low["b_inf_ratio"] < 0.6 < high["b_inf_ratio"] <= 1.1
    assert low["t_true_mean"] > high["t_true_mean"]


def test_malus_law_with_extinction_ratio():
    from simscatter import validate as V
    rows = V.malus_check()
    assert [r["extinction_ratio"] for r in rows][:2] == [np.inf, 300.0]
    assert all(r["max_rel_err"] < 1e-12 for r in rows)


def test_malus_check_would_see_a_wrong_leak(monkeypatch):
    """The closed form is independent of the implementation: a polarizer leaking twice as much fails."""
    from simscatter import camera
    from simscatter import validate as V
    orig = camera.micropolarizer_images
    monkeypatch.setattr(camera, "micropolarizer_images", lambda s, er: orig(s, er / 2.0 if np.isfinite(er) and er > 2 else er))
    rows = V.malus_check(extinction_ratios=(300.0,))
    assert rows[0]["max_rel_err"] > 1e-3


@pytest.mark.slow
def test_validate_command_writes_the_report(variant, tmp_path, default_scene, cli):
    out = tmp_path / "val"
    r = cli(["validate", "--scene", str(default_scene), "--out", str(out), "--quick",
             "--doses", "30", "--width", "8", "--height", "7", "--spp", "256"])
    assert r.exit_code == 0, r.output
    for name in ("report.md", "eq1_per_dose.csv", "beer_lambert.csv", "malus.csv", "summary.png", "dose_30ml.png",
                 "results.json", "schechner_karpel.csv", "eq1_rig_lights.csv"):
        assert (out / name).is_file(), name
    text = (out / "report.md").read_text()
    assert "Pixels with enough signal" in text and "| 30 |" in text and "## 4. Schechner-Karpel" in text
    assert "## 5. Eq. 1 with the rig's own lights" in text and "Not in this report" not in text
    for name in ("eq1_per_dose.csv", "eq1_rig_lights.csv"):
        assert "nan" not in (out / name).read_text().lower(), name


@pytest.mark.parametrize("args,msg", [
    (["--doses", "0"], "validate needs doses > 0 ml"),
    (["--doses", "ten"], "must be comma-separated numbers"),
    (["--seeds", "1"], "--seeds = 1 must be >= 2"),
    (["--width", "0"], "--width = 0 must be >= 1"),
])
def test_bad_input_is_exit_2_and_writes_nothing(tmp_path, args, msg, default_scene, cli):
    out = tmp_path / "val"
    r = cli(["validate", "--scene", str(default_scene), "--out", str(out)] + args)
    assert r.exit_code == 2
    assert r.output.strip().splitlines() == [f"simscatter: error: {r.output.split('error: ', 1)[1].strip()}"]
    assert msg in r.output
    assert not out.exists()
