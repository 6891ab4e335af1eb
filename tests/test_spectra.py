"""colour-science's CIE y-bar against the old hand-copied table, and lighting.spectrum on a grey card."""
from pathlib import Path

import numpy as np
import pytest

from simscatter.render.scene import register_plugins

from simscatter import camera, spectra
from simscatter.render import sensor

OLD = Path(__file__).parent / "data" / "cie1931_y_5nm_handcopy.csv"


def test_cmf_from_colour_science_equals_the_old_table():
    rows = [ln.split(",") for ln in OLD.read_text().splitlines()
            if ln and not ln.startswith("#") and not ln.startswith("wavelength")]
    wl_old, y_old = np.array(rows, float).T
    wl, y = camera.load_response("cie1931_y")
    assert wl[0] == 360 and wl[-1] == 830 and np.all(np.diff(wl) == 1.0)
    at = np.interp(wl_old, wl, y)
    assert np.abs(at - y_old).max() < 2e-7  # the copy's rounding (worst 1.0e-7, at 535 nm)
    g = np.arange(360.0, 831.0)
    old_int = np.trapezoid(np.interp(g, wl_old, y_old), g)
    new_int = np.trapezoid(np.interp(g, wl, y), g)
    assert new_int / old_int - 1 == pytest.approx(-1.05e-6, abs=3e-7)


def test_illuminants_are_one_at_560_nm_and_flat_is_unchanged():
    for name in ("LED-B3", "FL2", "A"):
        assert spectra.relative_power(name, [560.0])[0] == pytest.approx(1.0)
    assert spectra.radiance_dict("flat", 0.3) == {"type": "spectrum", "value": 0.3}
    wl, y = spectra.cie_y_bar()
    assert spectra.weighted_ratio("flat", wl, y) == pytest.approx(1.0)
    assert spectra.weighted_ratio("FL2", wl, y) == pytest.approx(0.8476, abs=1e-3)
    assert spectra.weighted_ratio("LED-B3", wl, y) == pytest.approx(0.9084, abs=1e-3)


def test_both_emitters_carry_the_spectrum(variant, quick_spec):
    from simscatter.materials import load_material
    from simscatter.medium import coefficients
    from simscatter.render.scene import scene_dict
    spec = quick_spec.with_overrides({"lighting.spectrum": "FL2"})
    d = scene_dict(spec, load_material(spec.object.material), coefficients(spec, 0.0))
    for rad in (d["environment"]["radiance"], d["ceiling"]["emitter"]["radiance"]):
        assert rad["type"] == "regular" and rad["wavelength_min"] == 360 and rad["wavelength_max"] == 830
    vals = np.array(d["ceiling"]["emitter"]["radiance"]["values"].split(","), float)
    assert vals[560 - 360] == pytest.approx(spec.lighting.ceiling_radiance)


@pytest.mark.parametrize("name", ["FL2", "LED-B3"])
def test_grey_card_s0_changes_as_the_spectra_predict(variant, name):
    """A grey Lambertian card under a constant environment, seen through the scene's sensor
    integrator (CIE y): S0 = albedo x radiance x integral(y E) / integral(y)."""
    import mitsuba as mi
    from simscatter.render.stokes import render_stokes
    register_plugins()
    wl, y = camera.load_response("cie1931_y")

    def s0(spectrum):
        scene = mi.load_dict({
            "type": "scene",
            "integrator": sensor.integrator_dict({"type": "path", "max_depth": 2}, wl, y),
            "sensor": {"type": "perspective", "fov": 20,
                       "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 3], target=[0, 0, 0], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}},
                       "sampler": {"type": "stratified", "sample_count": 16}},
            "env": {"type": "constant", "radiance": spectra.radiance_dict(spectrum, 1.0)},
            "card": {"type": "rectangle", "bsdf": {"type": "diffuse", "reflectance": {"type": "spectrum", "value": 0.5}}},
        })
        return render_stokes(scene, 7, 16)[..., 0].mean()

    flat, lit = s0("flat"), s0(name)
    assert flat == pytest.approx(0.5, rel=0.02)
    assert lit / flat == pytest.approx(spectra.weighted_ratio(name, wl, y), rel=0.01)
