"""The camera after the optics: micro-polarizer extinction, DoFP mosaic, sensor noise, exposure."""
import json
import math

import numpy as np
import pytest
import scipy.io
from PIL import Image

from simscatter import camera, polar
from simscatter.config import SpecError, load_scene


def _stokes_field(h, w, seed=0):
    """A smooth, partially polarized Stokes field (S0 > |S_lin|)."""
    y, x = np.mgrid[0:h, 0:w] / max(h, w)
    rng = np.random.default_rng(seed)
    a, b = rng.uniform(1, 3, 2)
    s0 = 1.0 + 0.5 * np.sin(a * x + b * y)
    dop = 0.2 + 0.6 * x
    phi = np.pi * y + 0.3
    return np.stack([s0, s0 * dop * np.cos(2 * phi), s0 * dop * np.sin(2 * phi), np.zeros_like(s0)], -1)


def test_ideal_polarizers_reproduce_the_ideal_images_exactly():
    s = _stokes_field(12, 10)
    assert np.array_equal(camera.micropolarizer_images(s, [math.inf] * 4), polar.four_angles(s))


def test_finite_extinction_ratio_lowers_dop_by_the_closed_form():
    s = _stokes_field(12, 10)
    true = polar.dolp(s)
    for er in (300.0, 20.0, 2.0):
        measured = polar.dolp(polar.stokes_from_images(camera.micropolarizer_images(s, er)))
        assert measured == pytest.approx(true * camera.dolp_scale(er), rel=1e-9)
        assert camera.dolp_scale(er) == pytest.approx((er - 1) / (er + 1))
    # one leaky polarizer: only its own image changes, by the partial-polarizer law
    imgs = camera.micropolarizer_images(s, [math.inf, 10.0, math.inf, math.inf])
    ideal = polar.four_angles(s)
    assert np.array_equal(imgs[..., [0, 2, 3]], ideal[..., [0, 2, 3]])
    assert imgs[..., 1] == pytest.approx(0.5 * (1.1 * s[..., 0] + 0.9 * s[..., 2]))
    with pytest.raises(ValueError, match=">= 1"):
        camera.micropolarizer_images(s, 0.5)


def test_mosaic_split_round_trip_is_exact_up_to_the_pixel_shifts():
    full = _stokes_field(16, 20)
    raw = camera.mosaic(full)
    four = camera.split(raw)
    assert four.shape == (8, 10, 4)
    ideal = polar.four_angles(full)
    # each angle image is the sensor pixels behind that polarizer: 90 at (0,0), 45 at (0,1), 135 at (1,0), 0 at (1,1)
    for (r, c), angle in (((0, 0), 90), ((0, 1), 45), ((1, 0), 135), ((1, 1), 0)):
        k = polar.ANGLES_DEG.index(angle)
        assert np.array_equal(four[..., k], ideal[r::2, c::2, k])
    # a field constant over each 2x2 super-pixel comes back exactly as Stokes
    block = np.repeat(np.repeat(full[::2, ::2], 2, axis=0), 2, axis=1)
    back = polar.stokes_from_images(camera.split(camera.mosaic(block)))
    assert back == pytest.approx(full[::2, ::2, :3], abs=1e-12)
    with pytest.raises(ValueError, match="even"):
        camera.mosaic(full[:15])


def test_sensor_noise_mean_and_variance_match_the_model():
    sensor = camera.SensorNoise(full_well_e=5000.0, read_noise_e=4.0, dark_current_e_per_s=100.0,
                                exposure_s=0.5, bit_depth=12)
    for value in (0.05, 0.4):
        x = np.full(400_000, value)
        y = sensor.apply(x, seed=[1, 2, 3])
        mean, var = sensor.expected(value)
        assert y.mean() == pytest.approx(mean, abs=4 * math.sqrt(var / x.size))
        assert y.var() == pytest.approx(var, rel=0.02)
        assert np.all((y >= 0) & (y <= 1)) and np.all(np.isfinite(y))
        # quantized to 12 bits
        assert np.allclose(y * 4095, np.round(y * 4095))
    assert np.array_equal(sensor.apply(np.full(100, 0.3), 7), sensor.apply(np.full(100, 0.3), 7))
    assert not np.array_equal(sensor.apply(np.full(100, 0.3), 7), sensor.apply(np.full(100, 0.3), 8))
    assert sensor.apply(np.full(10, 3.0), 0).max() == 1.0  # the full well clips
    with pytest.raises(ValueError, match="bit_depth"):
        camera.SensorNoise(full_well_e=5000.0, read_noise_e=4.0, dark_current_e_per_s=100.0, exposure_s=0.5,
                           bit_depth=9)


def test_auto_exposure_puts_the_clean_highlights_at_target():
    imgs = np.random.default_rng(0).uniform(0, 2.0, (50, 40, 4))
    g = camera.auto_gain(imgs)
    assert np.percentile(g * imgs, 99.5) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="black"):
        camera.auto_gain(np.zeros((4, 4, 4)))


@pytest.mark.parametrize("bad,msg", [
    ({"camera.extinction_ratio": [300, 300, 0.5, 300]}, r"extinction_ratio\[2\] = 0.5 is out of range"),
    ({"camera.bit_depth": 9}, "bit_depth = 9 is not allowed"),
    ({"camera.mosaic": "jpeg"}, "mosaic = 'jpeg' is not allowed"),
])
def test_bad_camera_settings_are_refused(bad, msg, quick_scene):
    with pytest.raises(SpecError, match=msg):
        load_scene(quick_scene).with_overrides(bad)


def test_infinite_extinction_is_accepted_and_recorded(tmp_path, quick_scene):
    spec = load_scene(quick_scene).with_overrides({"camera.extinction_ratio": [math.inf] * 4})
    assert spec.camera.extinction_ratio == [math.inf] * 4


@pytest.mark.slow
def test_mosaic_noise_and_auto_exposure_end_to_end(tmp_path, variant, cli, scene_file):
    scene = scene_file('[camera]\nmosaic = "png12"\nnoise = "sensor"\nexposure = "auto"\n'
                       'extinction_ratio = [300.0, 300.0, 300.0, inf]\n[render]\nwidth_px = 24\nheight_px = 20\nspp = 4\n',
                       name="mosaic")
    r = cli(["render", "--scene", str(scene), "--dose-ml", "30", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    raw_png = tmp_path / "o" / "MuS-Polar3D_Raw" / "Sphere_front" / "Sphere_front_3.png"
    raw = np.array(Image.open(raw_png))
    assert raw.shape == (40, 48) and raw.dtype == np.uint16 and raw.max() <= 4095
    assert (tmp_path / "o" / "MuS-Polar3D_Raw" / "Sphere_front" / "Sphere_front_0.png").is_file()
    m = scipy.io.loadmat(tmp_path / "o" / "MuS-Polar3D_Mat" / "Sphere_front_3.mat")
    # the .mat images are the split of the raw mosaic, 12-bit quantized
    assert np.allclose(m["images"], camera.split(raw / 4095.0), atol=1e-6)
    meta = json.loads((tmp_path / "o" / "MuS-Polar3D_Mat" / "Sphere_front_3.json").read_text())
    clean = json.loads((tmp_path / "o" / "MuS-Polar3D_Mat" / "Sphere_front_0.json").read_text())
    assert meta["sensor"]["exposure"] == "auto" and meta["sensor"]["gain_per_radiance"] > 0
    assert meta["sensor"]["gain_per_radiance"] == clean["sensor"]["gain_per_radiance"]  # set once, in clean water
    assert meta["sensor"]["extinction_ratio"][3] == "inf" and meta["sensor"]["render_px"] == [48, 40]
    assert meta["sensor"]["mosaic_angles_deg"] == [[90, 45], [135, 0]]
