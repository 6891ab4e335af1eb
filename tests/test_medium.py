"""The scene's medium comes from the emulsion model; the `medium` command; bad input."""
import json

import numpy as np
import pytest

from simscatter import optics
from simscatter.config import SpecError
from simscatter.medium import RENDER_WAVELENGTH_NM, coefficients


@pytest.mark.slow
def test_coefficients_follow_the_optics_model(quick_spec):
    c = coefficients(quick_spec, 30.0)
    mo = optics.medium_optics("intralipid20", 30.0, 36000.0, np.array([450.0, 550.0, 650.0]),
                              concentration_scale=quick_spec.medium.concentration_scale)
    assert [c.at("sigma_s_per_m", w) for w in (450, 550, 650)] == pytest.approx(mo.sigma_s_per_m, rel=1e-3)
    assert c.ntu == pytest.approx(optics.ntu(optics.stock("intralipid20"), 30.0, 36000.0,
                                             quick_spec.medium.concentration_scale))
    clear = coefficients(quick_spec, 0.0)
    assert max(clear.sigma_s_per_m) == 0.0 and clear.ntu == 0.0
    assert clear.at("sigma_a_per_m", 550) == pytest.approx(0.0565, rel=0.05)  # pure water, Pope & Fry
    # linear in the dilute limit
    c10, c20 = coefficients(quick_spec, 10.0), coefficients(quick_spec, 20.0)
    assert c20.at("sigma_s_per_m", 550) == pytest.approx(2 * c10.at("sigma_s_per_m", 550), rel=1e-3)
    assert len(c.sigma_s_per_m) == len(RENDER_WAVELENGTH_NM) and np.all(np.isfinite(c.sigma_t_per_m))
    fine = coefficients(quick_spec.with_overrides({"medium.wavelength_step_nm": 5.0}), 30.0)
    assert fine.wavelength_nm[:3] == (360.0, 365.0, 370.0) and fine.wavelength_nm[-1] == 830.0
    assert fine.at("sigma_s_per_m", 550) == pytest.approx(c.at("sigma_s_per_m", 550), rel=1e-3)


def test_scene_uses_the_spectral_medium(variant, quick_spec):
    from simscatter.materials import load_material
    from simscatter.render.scene import scene_dict
    c = coefficients(quick_spec, 40.0)
    d = scene_dict(quick_spec, load_material("resin"), c)
    med = d["tank_water"]["interior"]
    vals = np.array([float(v) for v in med["sigma_t"]["values"].split(",")])
    assert vals == pytest.approx(c.sigma_t_per_m)
    assert med["phase"]["type"] == "simscatter_mie"  # the default: the emulsion's Mie matrix
    assert np.array(med["phase"]["data"]).shape == (len(c.wavelength_nm), 2049, 4)
    # the table's asymmetry matches the optics' g at every render wavelength
    assert c.phase_table.g == pytest.approx(np.asarray(c.g), abs=1e-4)
    hg = scene_dict(quick_spec.with_overrides({"medium.phase": "hg"}), load_material("resin"),
                    coefficients(quick_spec.with_overrides({"medium.phase": "hg"}), 40.0))
    assert hg["tank_water"]["interior"]["phase"] == {"type": "hg", "g": pytest.approx(c.at("g", 550.0), abs=1e-6)}


@pytest.mark.parametrize("dose,msg", [(-1.0, r"dose_ml = -1.0 outside the allowed range \[0, "), (float("nan"), "dose_ml = nan outside"),
                                      (1e6, "dose")])
def test_bad_doses(quick_spec, dose, msg):
    with pytest.raises(SpecError, match=msg):
        coefficients(quick_spec, dose)


def test_unknown_stock(quick_spec):
    with pytest.raises(SpecError, match="unknown stock"):
        coefficients(quick_spec.with_overrides({"medium.stock": "mayonnaise"}), 10.0)


@pytest.fixture(scope="session")
def medium(cli, default_scene):
    """``medium(args)``: ``simscatter medium --scene scenes/mus_polar3d.toml args``."""
    return lambda args: cli(["medium", "--scene", str(default_scene), *args])


def test_medium_command_table_and_plot(tmp_path, medium):
    r = medium(["--plot", str(tmp_path / "m.png")])
    assert r.exit_code == 0, r.output
    rows = [l.split() for l in r.stdout.splitlines() if l.strip() and l.split()[0].replace(".", "").isdigit()]
    assert [float(x[0]) for x in rows] == [0, 10, 20, 30, 40, 50, 60]
    ntu = [float(x[2]) for x in rows]
    assert ntu[0] == 0 and np.all(np.diff(ntu) > 0)
    assert (tmp_path / "m.png").stat().st_size > 10000


def test_calibration_recovers_scale_and_offset(tmp_path, medium):
    stk = optics.stock("intralipid20")
    doses = [0, 10, 20, 30, 40, 50, 60]
    csv = tmp_path / "ntu.csv"
    csv.write_text("dose_ml,ntu\n" + "".join(f"{d},{optics.ntu(stk, d, 36000.0, 0.07, 0.8):.6f}\n" for d in doses))
    r = medium(["--calibrate", str(csv), "--doses", "0,60"])
    assert r.exit_code == 0, r.output
    assert "R^2 = 1.000000" in r.stdout
    scale = float(r.stdout.split("concentration_scale = ")[1].split()[0])
    assert scale == pytest.approx(0.07, rel=1e-3)


@pytest.mark.parametrize("content,needle", [("dose_ml,ntu\n10,abc\n", "ntu"), ("hello\n", "header"),
                                            ("dose_ml,ntu\n10,-5\n20,-9\n30,-20\n", "")])
def test_bad_calibration_exit_2(tmp_path, content, needle, medium):
    csv = tmp_path / "ntu.csv"
    csv.write_text(content)
    r = medium(["--calibrate", str(csv)])
    assert r.exit_code == 2 and r.stderr.startswith("simscatter: error:") and needle in r.stderr


def test_bad_medium_args_exit_2(medium):
    assert medium(["--stock", "mayonnaise"]).exit_code == 2
    assert medium(["--doses", "10,x"]).exit_code == 2
    assert medium(["--doses", "-10"]).exit_code == 2


def test_sidecar_records_the_medium(tmp_path, variant, quick_scene, cli):
    r = cli(["render", "--scene", str(quick_scene), "--dose-ml", "20", "--width", "16",
             "--height", "14", "--spp", "1", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    side = json.loads((tmp_path / "MuS-Polar3D_Mat" / "Sphere_front_2.json").read_text())
    m = side["medium"]
    assert m["stock"] == "intralipid20" and m["dose_ml"] == 20.0
    assert m["volume_fraction"] > 0 and m["ntu"] > 0
    assert m["summary"]["550_nm"]["sigma_s_per_m"] == pytest.approx(coefficients(
        __import__("simscatter.config", fromlist=["x"]).load_scene(quick_scene), 20.0).at("sigma_s_per_m", 550))
