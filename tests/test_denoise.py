"""render.denoise: the OIDN pass on the four analyzer images, its Stokes algebra, its bad input,
and what a capture records about it."""
import numpy as np
import pytest

from simscatter.denoise import denoise_stokes, measured_bias


def _field(h=96, w=128):
    """A smooth, partly polarized Stokes field: S0 ramps 0.2 -> 0.5, DoP 0.3, AoP 10 -> 50 deg."""
    y, x = np.mgrid[0:h, 0:w]
    s0 = 0.2 + 0.3 * x / (w - 1)
    aop = np.radians(10.0 + 40.0 * y / (h - 1))
    s = np.zeros((h, w, 4))
    s[..., 0], s[..., 1], s[..., 2] = s0, 0.3 * s0 * np.cos(2 * aop), 0.3 * s0 * np.sin(2 * aop)
    s[..., 3] = 0.01 * s0
    return s, aop


def _noisy(s, rel, seed):
    """Independent relative noise on each analyzer image, as separate renders would have it."""
    rng = np.random.default_rng(seed)
    i = [0.5 * (s[..., 0] + s[..., 1]), 0.5 * (s[..., 0] + s[..., 2]), 0.5 * (s[..., 0] - s[..., 1]), 0.5 * (s[..., 0] - s[..., 2])]
    i = [np.maximum(x * (1 + rel * rng.standard_normal(x.shape)), 0.0) for x in i]
    out = s.copy()
    out[..., 0] = 0.5 * sum(i)
    out[..., 1], out[..., 2] = i[0] - i[2], i[1] - i[3]
    return out


def _dop_aop(s):
    return np.hypot(s[..., 1], s[..., 2]) / s[..., 0], 0.5 * np.arctan2(s[..., 2], s[..., 1])


def test_off_returns_the_render_itself():
    s, _ = _field(8, 8)
    assert denoise_stokes(s, "off") is s


@pytest.mark.parametrize("images", ["three", "four"])
def test_oidn_cuts_noise_and_keeps_the_means(images):
    clean, aop = _field()
    noisy = _noisy(clean, 0.3, seed=1)
    den = denoise_stokes(noisy, "oidn", images)
    assert den.shape == noisy.shape and np.isfinite(den).all()
    err = lambda img: np.sqrt(np.mean((img[..., 0] - clean[..., 0]) ** 2)) / clean[..., 0].mean()
    assert err(den) < 0.5 * err(noisy)                              # at least 2x less noise on S0
    assert den[..., 0].mean() == pytest.approx(clean[..., 0].mean(), rel=0.02)
    dop_n, aop_n = _dop_aop(noisy)
    dop_d, aop_d = _dop_aop(den)
    # the noisy DoP is biased upwards by the noise; the denoised one is close to the truth
    assert abs(dop_d.mean() - 0.3) < 0.03 < abs(dop_n.mean() - 0.3)
    mae = lambda a: np.degrees(np.abs(np.angle(np.exp(2j * (a - aop))))).mean() / 2
    assert mae(aop_d) < 0.5 * mae(aop_n) and mae(aop_d) < 5.0
    assert (dop_d <= 1.0 + 1e-9).all()
    assert np.array_equal(den[..., 3], noisy[..., 3])                # S3: no analyzer sees it


@pytest.mark.parametrize("images", ["three", "four"])
def test_fully_polarized_light_stays_physical(images):
    s, _ = _field(64, 64)
    s[..., 1:3] /= 0.3                                               # DoP 1
    den = denoise_stokes(_noisy(s, 0.2, seed=2), "oidn", images)
    dop, _ = _dop_aop(den)
    assert (dop <= 1.0 + 1e-9).all() and dop.mean() > 0.8


@pytest.mark.parametrize("bad, needle", [(np.full((4, 4, 4), np.nan), "NaN"), (np.zeros((4, 4)), "shape")])
def test_bad_renders_are_refused(bad, needle):
    with pytest.raises(ValueError, match=needle):
        denoise_stokes(bad, "oidn")


def test_unknown_method_is_refused():
    with pytest.raises(ValueError, match="choose one of"):
        denoise_stokes(_field(4, 4)[0], "bm3d")
    with pytest.raises(ValueError, match="denoise_images"):
        denoise_stokes(_field(4, 4)[0], "oidn", "two")
    with pytest.raises(ValueError, match="denoise_quality"):
        denoise_stokes(_field(4, 4)[0], "oidn", "three", "best")


def test_three_analyzers_fix_s0_s2_exactly_and_are_non_negative():
    """Malus at 0/60/120 deg and back: the identity on S0..S2; every physical vector (DoP <= 1)
    gives non-negative images, and a fully polarized one a zero where the analyzer crosses it."""
    from simscatter.denoise import THREE_ANGLES_DEG, _from_analyzers3
    from simscatter.polar import analyzer_images

    def _analyzers3(s):
        return analyzer_images(s, THREE_ANGLES_DEG)
    rng = np.random.default_rng(4)
    s0 = rng.uniform(0.1, 2.0, 500)
    dop, psi = rng.uniform(0, 1, 500), rng.uniform(0, np.pi, 500)
    s = np.stack([s0, s0 * dop * np.cos(2 * psi), s0 * dop * np.sin(2 * psi)], axis=-1)
    i = _analyzers3(s)
    assert (i >= -1e-12).all()
    np.testing.assert_allclose(np.stack(_from_analyzers3(i), axis=-1), s, atol=1e-12)
    # horizontal light, fully polarized: I(0) = S0, I(60) = I(120) = S0 cos^2(60 deg) = S0 / 4
    np.testing.assert_allclose(_analyzers3(np.array([1.0, 1.0, 0.0])), [1.0, 0.25, 0.25], atol=1e-12)


def test_bad_scene_key_is_refused(quick_spec):
    from simscatter.config import SpecError
    with pytest.raises(SpecError, match="render.denoise"):
        quick_spec.with_overrides({"render.denoise": "yes"})


def test_capture_records_the_denoiser_and_its_measured_bias(variant, quick_spec):
    from simscatter.capture import capture
    from simscatter.materials import load_material
    spec = quick_spec.with_overrides({"render.width_px": 32, "render.height_px": 27, "render.spp": 4})
    mat = load_material(spec.object.material)
    off, _ = capture(spec, mat, "front", 30.0, k=3, seed=5, with_clean=False)
    on, _ = capture(spec.with_overrides({"render.denoise": "oidn"}), mat, "front", 30.0, k=3, seed=5,
                    with_clean=False)
    assert off.metadata["denoise"] == {"method": "off"}
    d = on.metadata["denoise"]
    assert d["method"] == "oidn" and "Open Image Denoise" in d["library"]
    # a 32x27 frame is not one the quality benchmark measures: no bias is quoted for it
    assert d["bias_measured"] is None and "32x27 px (not a frame size" in d["bias_setting"] and d["images"] == "four"
    assert on.metadata["seed"] == 5 and np.isfinite(on.images).all()
    # the same render, denoised: smoother (less pixel-to-pixel variation) and about as bright
    rough = lambda img: np.abs(np.diff(img[..., 0], axis=1)).mean()
    assert rough(on.stokes) < 0.7 * rough(off.stokes)
    assert on.stokes[..., 0].mean() == pytest.approx(off.stokes[..., 0].mean(), rel=0.1)
    assert "denoise" in on.timings_s


def test_the_sidecar_quotes_the_bias_measured_at_the_captures_own_frame_size():
    """The full frame (and its crops) quote the full-size measurement, the preview's 306x256 its own
    (they differ: the denoiser's bias depends on the pixel size), any other frame none."""
    from types import SimpleNamespace
    from simscatter.denoise import sidecar_entry
    render = SimpleNamespace(denoise="oidn", denoise_images="four", denoise_quality="high")
    full, preview = sidecar_entry(render, 4, (1224, 1024)), sidecar_entry(render, 4, (306, 256))
    assert full["bias_setting"] == "4 spp, oidn four high"
    assert preview["bias_setting"] == "4 spp, oidn four high (preview size)"
    settings = measured_bias()["settings"]
    assert full["bias_measured"] == settings["4 spp, oidn four high"]
    assert preview["bias_measured"] == settings["4 spp, oidn four high (preview size)"] != full["bias_measured"]
    assert sidecar_entry(render, 4, (320, 268))["bias_measured"] is None
