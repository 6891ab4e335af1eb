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
        assert [e["dose_ml"] for e in m["doses"]] == list(R.DOSES_ML)
        for e in m["doses"]:       # each dose at its planned depth, from seeds no other piece or half shares
            assert e["spp_per_half"] >= R.DOSE_SPP_PER_HALF[e["dose_ml"]], (w.name, e)
            seeds = [s for half in e["seeds"] for s in half]
            assert len(e["seeds"]) == 2 and len(set(seeds)) == len(seeds), (w.name, e)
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


@pytest.mark.requires_jit
def test_a_reference_keeps_what_it_holds_and_resumes_from_its_pieces(variant, tmp_path, monkeypatch):
    """render_reference renders only the doses the file lacks at their depth, each half from pieces of
    its own seeds; a piece a killed run left behind is read, not rendered again, and removed at the end."""
    from simscatter.bench import references as RR
    monkeypatch.setattr(RR, "PIECE_SPP", 16)
    w, out = R.window("vase_resin"), tmp_path / "reference_vase_resin.npz"
    RR.render_reference(w, {0.0: 16, 60.0: 32}, out=out, log=lambda m: None)
    first = np.load(out)
    pieces = tmp_path / "reference_vase_resin.pieces"
    left, _ = RR._piece(w, 10.0, 0, 0, 16, pieces, lambda m: None)        # what a killed run leaves
    calls = []
    real = RR.render_window
    monkeypatch.setattr(RR, "render_window", lambda *a, **k: calls.append(k["doses_ml"]) or real(*a, **k))
    RR.render_reference(w, {0.0: 16, 10.0: 16, 60.0: 32}, out=out, log=lambda m: None)
    assert calls == [(10.0,)]                      # 10 ml's second half only: 0 and 60 ml were held deep enough
    with np.load(out) as z:
        import json
        meta = json.loads(str(z["meta"]))
        assert meta["doses_ml"] == [0.0, 10.0, 60.0]
        np.testing.assert_array_equal(z["a"][1], left.astype(np.float32))
        np.testing.assert_array_equal(z["a"][[0, 2]], first["a"])
        e60 = meta["doses"][2]
        assert e60["spp_per_half"] == 32 and e60["seeds"] == [[RR.piece_seed(60.0, h, k) for k in (0, 1)] for h in (0, 1)]
    assert not pieces.exists()
