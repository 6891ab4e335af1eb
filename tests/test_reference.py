"""The shipped converged reference windows (simscatter/reference.py): what they hold, that their two
halves agree within their own noise, and that a short fresh render agrees with them."""
import numpy as np
import pytest

from simscatter import reference as R
from simscatter.bench.references import render_window


def _z(diff: np.ndarray) -> float:
    """Mean of per-pixel differences over its standard error."""
    return float(diff.mean() / (diff.std(ddof=1) / np.sqrt(diff.size)))


def test_every_window_ships_a_reference_with_its_provenance():
    assert R.available() == [w.name for w in R.WINDOWS]
    for w in R.WINDOWS:
        ref = R.load(w.name)
        assert ref.doses_ml == R.DOSES_ML
        assert ref.a.shape == ref.b.shape == (len(R.DOSES_ML), R.WINDOW_H_PX, R.WINDOW_W_PX, 4)
        assert np.isfinite(ref.a).all() and np.isfinite(ref.b).all()
        assert 0.25 < ref.mask.mean() < 0.75, w.name           # object and backdrop both in the window
        m = ref.meta
        assert m["spp_per_half"] >= 10000 and len(set(m["seeds"])) == 2
        assert m["code_commit"] not in ("", "unknown") and m["command"].startswith("python -m simscatter.bench")
        assert m["window"]["x_px"] == w.x_px and m["overrides"] == w.overrides


def test_the_halves_agree_within_their_noise_and_it_is_small():
    for w in R.WINDOWS:
        ref = R.load(w.name)
        for i, d in enumerate(ref.doses_ml):
            for region in ref.regions():
                for k in range(3):       # S0, S1, S2: unbiased, so the halves' means agree
                    assert abs(_z(ref.a[i][region][:, k] - ref.b[i][region][:, k])) < 4.5, (w.name, d, k)
                # each half's per-pixel relative noise of S0: (a - b) / sqrt 2; the mean's is 1/sqrt 2 of it
                s0 = 0.5 * (ref.a[i][region][:, 0] + ref.b[i][region][:, 0])
                rel = np.std(ref.a[i][region][:, 0] - ref.b[i][region][:, 0]) / 2 / s0.mean()
                assert rel < 0.03, (w.name, d, rel)


@pytest.mark.requires_jit
def test_a_short_fresh_render_matches_the_reference_within_its_noise(variant):
    """A 64-spp render of the window at 30 ml on its own (the reference's 30 ml came from a dose
    series pass): per region, the mean differences of S0, S1 and S2 are within their standard error."""
    w = R.window("vase_resin")
    img, _ = render_window(w, 64, seed=123, doses_ml=(30.0,))
    ref = R.load(w.name)
    r = 0.5 * (ref.a[ref.dose_index(30.0)] + ref.b[ref.dose_index(30.0)])
    for region in ref.regions():
        for k in range(3):
            assert abs(_z(img[0][region][:, k] - r[region][:, k])) < 4.5, k
    # not vacuous: the same render against the 60 ml reference is far off
    r60 = 0.5 * (ref.a[ref.dose_index(60.0)] + ref.b[ref.dose_index(60.0)])
    assert abs(_z(img[0][ref.mask][:, 0] - r60[ref.mask][:, 0])) > 10


def test_blocks_are_the_box_filtered_reference():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(0.1, 1, (2, 1, 8, 8, 4))
    mask = np.zeros((8, 8), bool)
    mask[:, :5] = True                     # block column 0 wholly object, column 1 mixed
    ref = R.Reference(R.WINDOWS[0], (0.0,), a, b, mask, {})
    blk = ref.blocks(4)
    mask[:, :5] = False
    mask[4:, :4] = True                    # now block (1, 0) only: and the backdrop is every other whole block
    obj2, bd2 = R.Reference(R.WINDOWS[0], (0.0,), a, b, mask, {}).blocks(4).regions()
    assert obj2.tolist() == [[False, False], [True, False]] and bd2.tolist() == [[True, True], [False, True]]
    np.testing.assert_allclose(blk.a[0, 1, 1], a[0, 4:, 4:].mean(axis=(0, 1)))
    obj, bd = blk.regions()
    assert obj.tolist() == [[True, False], [True, False]] and not (obj & bd).any()
    assert bd.tolist() == [[False, False], [False, False]]   # block column 1 holds 1 object column of 4


def test_an_unknown_window_is_named():
    with pytest.raises(ValueError, match="unknown reference window 'teapot'.*vase_resin"):
        R.window("teapot")
