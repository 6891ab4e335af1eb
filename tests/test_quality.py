"""The quality figures against a two-half reference (simscatter/quality.py): synthetic Stokes images
with known noise and known bias, the reference's own noise subtracted, and bad input."""
import numpy as np
import pytest

from simscatter import polar, quality


def _truth(h=200, w=200):
    """A smooth Stokes field: S0 0.2-0.5, DoP 0-0.4 across the frame, AoP turning with the row."""
    y, x = np.mgrid[0:h, 0:w] / np.array([h, w])[:, None, None]
    s0 = 0.2 + 0.3 * x
    dop = 0.4 * y
    aop = np.pi * (0.1 + 0.6 * x * y)
    return np.stack([s0, s0 * dop * np.cos(2 * aop), s0 * dop * np.sin(2 * aop)], axis=-1)


def _noisy(img, sigma_s0, sigma_lin, rng):
    out = img.copy()
    out[..., 0] += rng.normal(0, sigma_s0, img.shape[:-1])
    out[..., 1:] += rng.normal(0, sigma_lin, img.shape[:-1] + (2,))
    return out


def test_recovers_known_noise_and_bias_through_a_noisier_reference():
    """Test image: S0 3% high and noise 0.01; reference halves three times noisier (0.03 each): the
    S0 error and bias come out as measured against the noise-free truth (S0 is linear: the
    subtraction is exact in expectation), and the floor as the reference's own noise."""
    rng = np.random.default_rng(7)
    truth = _truth()
    mask = np.ones(truth.shape[:-1], bool)
    test = _noisy(truth * np.array([1.03, 1.0, 1.0]), 0.01, 0.004, rng)
    a, b = _noisy(truth, 0.03, 0.012, rng), _noisy(truth, 0.03, 0.012, rng)
    q = quality.region_quality(test, a, b, mask)
    want_s0 = np.sqrt(np.mean((test[..., 0] - truth[..., 0]) ** 2)) / truth[..., 0].mean()
    assert q["s0_rel_rmse"] == pytest.approx(want_s0, rel=0.04)
    assert q["s0_bias"] == pytest.approx(0.03, abs=0.003)
    assert q["s0_ref_floor"] == pytest.approx(0.03 / np.sqrt(2) / truth[..., 0].mean(), rel=0.03)


def test_recovers_dop_and_aop_errors_through_a_cleaner_reference():
    """DoP and AoP are not linear in the Stokes vector, so their floor is subtracted to first order:
    with reference halves three times cleaner than the test (as converged references are), the
    DoP and AoP errors come out as measured against the noise-free truth (to 6%)."""
    rng = np.random.default_rng(11)
    truth = _truth()
    mask = np.ones(truth.shape[:-1], bool)
    test = _noisy(truth, 0.01, 0.012, rng)
    a, b = _noisy(truth, 0.003, 0.004, rng), _noisy(truth, 0.003, 0.004, rng)
    q = quality.region_quality(test, a, b, mask)
    want_dop = np.sqrt(np.mean((polar.dolp(test) - polar.dolp(truth)) ** 2))
    assert q["dop_rmse"] == pytest.approx(want_dop, rel=0.06)
    pol = polar.dolp(0.5 * (a + b)) >= quality.AOP_MIN_DOP
    err = np.mod(polar.aolp(test) - polar.aolp(truth) + np.pi / 2, np.pi) - np.pi / 2
    want_aop = np.degrees(np.sqrt(np.mean(err[pol] ** 2)))
    assert q["aop_rmse_deg"] == pytest.approx(want_aop, rel=0.06)
    assert abs(q["aop_bias_deg"]) < 0.3 and q["aop_pixels"] == int(pol.sum())


def test_an_exact_test_image_has_no_error_and_a_rotated_one_its_angle():
    rng = np.random.default_rng(3)
    truth = _truth()
    mask = np.zeros(truth.shape[:-1], bool)
    mask[:, 100:] = True
    a, b = _noisy(truth, 0.002, 0.001, rng), _noisy(truth, 0.002, 0.001, rng)
    q = quality.region_quality(truth, a, b, mask)
    assert q["s0_rel_rmse"] < 0.002 and abs(q["s0_bias"]) < 0.001 and q["dop_rmse"] < 0.002
    theta = np.radians(5.0)   # the polarization turned by 5 deg: S1, S2 rotate by 10 deg
    rot = truth.copy()
    rot[..., 1] = truth[..., 1] * np.cos(2 * theta) - truth[..., 2] * np.sin(2 * theta)
    rot[..., 2] = truth[..., 1] * np.sin(2 * theta) + truth[..., 2] * np.cos(2 * theta)
    q = quality.region_quality(rot, a, b, mask)
    assert q["aop_bias_deg"] == pytest.approx(5.0, abs=0.05)
    assert q["aop_rmse_deg"] == pytest.approx(5.0, rel=0.02)
    assert q["dop_rmse"] < 0.002                       # a rotation keeps the degree


def test_aop_bias_is_that_of_the_mean_stokes_vector_and_needs_enough_pixels():
    """Weakly polarized pixels (DoP 0.06) under heavy noise on S1, S2 (0.03 against |S12| 0.03):
    unbiased, so the mean Stokes vector's angle moves by well under a degree; a region with fewer
    than AOP_MIN_PIXELS polarized pixels gets no AoP figures."""
    rng = np.random.default_rng(5)
    h = w = 120
    truth = np.zeros((h, w, 3))
    truth[..., 0] = 0.5
    truth[..., 1], truth[..., 2] = 0.03 * np.cos(np.radians(40)), 0.03 * np.sin(np.radians(40))
    test = _noisy(truth, 0.01, 0.03, rng)
    a, b = _noisy(truth, 0.001, 0.001, rng), _noisy(truth, 0.001, 0.001, rng)
    q = quality.region_quality(test, a, b, np.ones((h, w), bool))
    assert q["aop_rmse_deg"] > 20 and abs(q["aop_bias_deg"]) < 1.0
    few = np.zeros((h, w), bool)
    few[0, :quality.AOP_MIN_PIXELS - 1] = True
    q = quality.region_quality(test, a, b, few)
    assert q["aop_pixels"] == quality.AOP_MIN_PIXELS - 1 and q["aop_bias_deg"] is None and q["aop_rmse_deg"] is None


def test_bad_input_is_refused():
    t = _truth(10, 10)
    with pytest.raises(ValueError, match="do not match"):
        quality.region_quality(t, t, t[:5], np.ones((10, 10), bool))
    with pytest.raises(ValueError, match="no pixel"):
        quality.region_quality(t, t, t, np.zeros((10, 10), bool))
    with pytest.raises(ValueError, match="not positive"):
        quality.region_quality(t, -t, -t, np.ones((10, 10), bool))


def test_sensor_noise_at_mid_grey_is_the_shot_noise_of_the_default_camera(default_scene):
    """~1 / sqrt(0.5 x full well) = 0.0138 for the default rig's 10,500 e- (read noise, dark current
    and quantization add under 1%)."""
    from simscatter.config import load_scene
    from simscatter.camera import sensor_noise
    spec = load_scene(default_scene)
    noise = sensor_noise(spec)
    r = quality.sensor_relative_noise(noise, 0.5)
    assert r == pytest.approx(1 / np.sqrt(0.5 * spec.camera.full_well_e), rel=0.01)
    assert quality.sensor_relative_noise(noise, 0.1) > r


def test_each_analyzer_images_error_holds_the_linear_part_s0_leaves_out():
    """Noise on S1 alone: S0's error is nil, I0's and I90's are sigma / 2 over their means, I45's and
    I135's nil (they do not see S1); an exact reference (two equal halves) has no floor."""
    from simscatter.quality import region_quality
    rng = np.random.default_rng(3)
    ref = np.zeros((60, 50, 4))
    ref[..., 0], ref[..., 1], ref[..., 2] = 1.0, 0.2, -0.1
    test = ref.copy()
    test[..., 1] += rng.normal(0.0, 0.05, (60, 50))
    q = region_quality(test, ref, ref, np.ones((60, 50), bool))
    assert q["s0_rel_rmse"] == 0.0 and q["i45_rel_rmse"] < 1e-12 and q["i135_rel_rmse"] < 1e-12
    for t, mean in ((0, 0.6), (90, 0.4)):
        assert q[f"i{t}_mean"] == pytest.approx(mean)
        assert q[f"i{t}_rel_rmse"] == pytest.approx(0.025 / mean, rel=0.05)
