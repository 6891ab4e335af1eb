"""bench --quality (simscatter/bench/quality.py): its evaluation on one window at a tiny sample
count, and the time model per full-size capture."""
import numpy as np
import pytest

from simscatter.bench import quality as BQ


@pytest.mark.requires_jit
def test_the_denoiser_is_closer_to_the_reference_than_its_4_spp_render(variant):
    from simscatter.config import load_scene
    from simscatter.camera import sensor_noise
    spec = load_scene("mus_polar3d").with_overrides({"camera.noise": "sensor"})
    settings = {"4 spp, off": (4, "off", False), "4 spp, oidn three high": (4, "oidn three high", False)}
    res = BQ._evaluate([BQ.R.window("vase_resin")], settings, spec.camera.exposure_gain, sensor_noise(spec),
                       log=lambda m: None)
    for dose in ("0", "30", "60"):
        raw, den = (res[label]["vase_resin"][dose] for label in settings)
        for region in ("object", "backdrop"):
            assert np.isfinite(raw[region]["s0_rel_rmse"]) and raw[region]["s0_x_sensor"] > 5
            assert den[region]["s0_rel_rmse"] < 0.5 * raw[region]["s0_rel_rmse"], (dose, region)
    worst = BQ._worst(res["4 spp, off"])
    assert not BQ.meets_dataset_bar(worst)      # 4 undenoised samples are tens of times the sensor's noise


def test_capture_time_scales_the_renders_with_spp_and_adds_the_denoiser_twice():
    costs = {"spp_probe": 4, "clean_s": 10.0, "turbid_s": 20.0, "pass_s": 30.0, "fixed_s": 6.0,
             "denoise_s": {"oidn three high": 1.5, "oidn four high": 6.0}}
    assert BQ.capture_minutes(costs, 4, "off") == pytest.approx(36.0 / 60)
    assert BQ.capture_minutes(costs, 16, "off") == pytest.approx((4 * 30.0 + 6.0) / 60)
    assert BQ.capture_minutes(costs, 16, "oidn three high") == pytest.approx((4 * 30.0 + 6.0 + 3.0) / 60)
    # the twin: per object-view a clean render and one pass, half the fixed part and a denoiser call per sample
    assert BQ.twin_hours(costs, 4, "off", 1, 7) == pytest.approx((40.0 + 7 * 3.0) / 3600)
