"""The oracle's truth maps on a real (tiny) render: B off the mask is the sample's images, B on the
mask is darker, t is the closed-form response-weighted Beer-Lambert transmission."""
import pytest
import numpy as np

from simscatter.simulate.truth import compute_truth, response_weighted_transmission


def test_response_weighted_transmission_closed_form():
    wl = np.array([400.0, 500.0, 600.0])
    sig = np.array([1.0, 2.0, 3.0])
    L = np.array([[0.0, 0.1], [0.2, 0.5]])
    flat = response_weighted_transmission(wl, np.full(3, 2.0), L, wl, np.ones(3))
    np.testing.assert_allclose(flat, np.exp(-2.0 * L), rtol=1e-12)
    # a response seeing only 500 and 600 nm, twice as much at 600
    got = response_weighted_transmission(wl, sig, L, wl, [0.0, 1.0, 2.0])
    np.testing.assert_allclose(got, (np.exp(-2 * L) + 2 * np.exp(-3 * L)) / 3, rtol=1e-12)


@pytest.mark.slow
def test_backscatter_truth_matches_the_sample_off_the_object(variant, quick_spec):
    from simscatter.capture import capture
    from simscatter.materials import load_material
    spec = quick_spec.with_overrides({"render.width_px": 32, "render.height_px": 27, "render.spp": 16})
    mat = load_material("resin")
    sample, _ = capture(spec, mat, "front", 60.0, k=6, seed=3, spp=16, with_clean=False)
    tr = compute_truth(spec, mat, "front", 60.0, seed=3, spp=16, gain=sample.metadata["sensor"]["gain_per_radiance"])
    mask, img = sample.ground_truth.mask, sample.images.astype(np.float64)
    np.testing.assert_array_equal(tr.mask, mask)
    assert 0.1 < mask.mean() < 0.6
    # off the object: the same scene and seed, only the object's light scattered in the water differs
    off = ~mask
    rel = np.abs(tr.B[off] - img[off]).mean() / img[off].mean()
    assert rel < 0.25, rel
    assert tr.B[off].mean() <= img[off].mean()  # the absorber adds nothing
    # on the object: the veiling light alone is much darker than the object seen through it
    assert tr.B[mask].mean() < 0.6 * img[mask].mean()
    # t: 0 < t < t_clean <= 1 on the mask (60 ml over ~10 cm of water), 1 off it
    assert np.all((tr.t[mask] > 0.05) & (tr.t[mask] < tr.t_clean[mask])) and np.all(tr.t_clean <= 1)
    np.testing.assert_array_equal(tr.t[off], 1.0)
    # the object's light arrives direct and scattered forward: more than the direct part, and,
    # relative to clean water, at most 1 (up to Monte Carlo noise)
    assert np.all(tr.t_object[off] == 1.0)
    assert np.median(tr.t_object[mask] / tr.t[mask]) > 1.1 and np.median(tr.t_object[mask]) < 1.0
    L = sample.ground_truth.water_path_m[mask]
    assert L.min() > 0.05


def test_under_a_denoiser_the_truth_renders_are_denoised_like_the_sample(variant, quick_spec):
    """render.denoise on: B (and t_object) come from the same renders through the same denoiser, so
    B matches the denoised sample off the object closer than the undenoised B matches it, and is smoother."""
    from simscatter.capture import capture
    from simscatter.materials import load_material
    mat = load_material("resin")
    spec = quick_spec.with_overrides({"render.spp": 4, "render.denoise": "oidn"})
    sample, _ = capture(spec, mat, "front", 60.0, k=6, seed=3, with_clean=False)
    gain = sample.metadata["sensor"]["gain_per_radiance"]
    den = compute_truth(spec, mat, "front", 60.0, seed=3, spp=4, gain=gain)
    raw = compute_truth(spec.with_overrides({"render.denoise": "off"}), mat, "front", 60.0, seed=3, spp=4, gain=gain)
    off = ~den.mask
    img = sample.images.astype(np.float64)
    err = lambda b: np.sqrt(np.mean((b[off] - img[off]) ** 2))
    assert err(den.B) < 0.5 * err(raw.B)
    rough = lambda b: np.abs(np.diff(b[..., 0], axis=1)).mean()
    assert rough(den.B) < 0.5 * rough(raw.B)
