"""The spectral response route: simscatter_sensor against polarizer + specfilm reference renders."""
import numpy as np
import pytest

from simscatter.render.scene import register_plugins

from simscatter import camera, polar
from simscatter.config import SpecError
from simscatter.render import sensor

R = 24
# a narrow response, far from luminance, so the weighting is what is tested
TRIANGLE = (np.array([450.0, 550.0, 640.0]), np.array([0.0, 1.0, 0.0]))


def _regular(lo, hi, values):
    return {"type": "regular", "wavelength_min": lo, "wavelength_max": hi,
            "values": ", ".join(f"{v:.8g}" for v in values)}


def _scene(integrator, film, extra=None, spp=256):
    """A camera on +z (y up) sees a glossy coloured plane turned 56 deg about y: it reflects a
    coloured sky near Brewster's angle (strongly polarized along y), and diffuses a little."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    d = {"type": "scene", "integrator": integrator,
         "sensor": {"type": "perspective", "fov": 20,
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
                    "film": film, "sampler": {"type": "independent", "sample_count": spp}},
         "env": {"type": "constant", "radiance": _regular(400, 700, [0.5, 1.5, 1.0, 0.3])},
         "plane": {"type": "rectangle", "to_world": T().rotate([0, 1, 0], 56.0).scale(3.0),
                   "bsdf": {"type": "pplastic", "diffuse_reflectance": _regular(400, 700, [0.08, 0.02, 0.06]),
                            "alpha": 0.1}}}
    d.update(extra or {})
    return mi.load_dict(d)


def _ours(response, seed=1, spp=256):
    from simscatter.render.stokes import render_stokes
    register_plugins()
    film = {"type": "hdrfilm", "width": R, "height": R, "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    return render_stokes(_scene(sensor.integrator_dict({"type": "path", "max_depth": 4}, *response), film, spp=spp), seed)


def test_response_weighted_stokes_match_polarizer_and_specfilm_renders(variant):
    import mitsuba as mi
    from simscatter.render.scene import polarizer_sheet
    lo, hi, values = sensor.regular_response(*TRIANGLE)
    ours = polar.four_angles(_ours(TRIANGLE))
    ref = []
    for t in polar.ANGLES_DEG:  # the analyzer in front of the lens, Mitsuba's theta = -t
        film = {"type": "specfilm", "width": R, "height": R, "rfilter": {"type": "box"}, "band": _regular(lo, hi, values)}
        # just in front of the lens and just covering the view: a larger sheet would also polarize the light
        scene = _scene({"type": "path", "max_depth": 4}, film, {"analyzer": polarizer_sheet(4.9, -t, 0.05)})
        ref.append(np.array(mi.render(scene, seed=2))[..., 0])
    ref = np.stack(ref, -1) / np.trapezoid(values, dx=1.0)  # specfilm does not divide by the response's integral
    o, r = ours.mean((0, 1)), ref.mean((0, 1))
    assert o == pytest.approx(r, rel=0.02)
    # and the polarization: strong here, so a wrong weighting or frame would show
    so, sr = polar.stokes_from_images(o), polar.stokes_from_images(r)
    assert polar.dolp(sr) > 0.3
    assert so[1] == pytest.approx(sr[1], rel=0.03) and abs(so[2] - sr[2]) < 0.03 * abs(sr[1])


def test_a_flat_spectrum_reads_one_with_any_response(variant):
    import mitsuba as mi
    from simscatter.render.stokes import render_stokes
    register_plugins()
    film = {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    for response in (TRIANGLE, camera.load_response("cie1931_y")):
        scene = mi.load_dict({"type": "scene", "integrator": sensor.integrator_dict({"type": "path"}, *response),
                              "sensor": {"type": "perspective", "film": film,
                                         "sampler": {"type": "independent", "sample_count": 256}},
                              "env": {"type": "constant", "radiance": {"type": "spectrum", "value": 1.0}}})
        s = render_stokes(scene, 3)
        assert s[..., 0].mean() == pytest.approx(1.0, rel=0.01)
        assert np.abs(s[..., 1:]).max() < 1e-6


def test_luminance_response_equals_the_stokes_integrators_y(variant):
    """With the CIE y response the sensor route reproduces what stokes(volpath) + Y gave before."""
    from simscatter.render.stokes import render_stokes
    film = {"type": "hdrfilm", "width": R, "height": R, "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    ours = _ours(camera.load_response("cie1931_y"), seed=4)
    theirs = render_stokes(_scene({"type": "stokes", "integrator": {"type": "path", "max_depth": 4}}, film), 5)
    assert ours[..., 0].mean() == pytest.approx(theirs[..., 0].mean(), rel=0.02)
    assert ours[..., 1].mean() == pytest.approx(theirs[..., 1].mean(), rel=0.03)
    assert abs(theirs[..., 1].mean()) > 0.3 * theirs[..., 0].mean()


def test_bad_responses_are_refused(tmp_path):
    with pytest.raises(SpecError, match="not found"):
        camera.load_response("imx999")
    (tmp_path / "r.csv").write_text("wavelength_nm,response\n500,1\n490,2\n")
    with pytest.raises(SpecError, match="increase"):
        camera.load_response(str(tmp_path / "r.csv"))
    (tmp_path / "s.csv").write_text("500;1\n")
    with pytest.raises(SpecError, match="two numeric columns"):
        camera.load_response(str(tmp_path / "s.csv"))
    wl, r = camera.load_response("cie1931_y")
    assert wl[0] == 360 and wl[-1] == 830 and r.max() == pytest.approx(1.0, abs=1e-3)


def test_a_missing_response_file_is_bad_input(tmp_path, cli, scene_file):
    scene = scene_file('[camera]\nspectral_response = "nope.csv"\n')
    r = cli(["render", "--scene", str(scene), "--dose-ml", "10", "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "spectral response 'nope.csv' not found" in r.output
    assert not any((tmp_path / "o").rglob("*.mat"))
