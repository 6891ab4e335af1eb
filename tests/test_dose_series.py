"""One pass, every dose: ``simscatter_tank``'s dose series (render/tank.py ``dose_mix``).

The log-space mixture weights against direct float64 products up to 300 scattering events; a pass
with one dose against today's single-dose render; white furnace and Beer-Lambert with several doses
per pass; and each dose of a 10-60 ml pass against that dose's own render (3 standard errors, per
pixel z-scores)."""
import dataclasses
import itertools

import numpy as np
import pytest

from simscatter._paths import data_dir


def _direct(n, L_f, sig_s, sig_t, terms, q=None):
    """W_d[k] of dose_mix as direct products in extended precision (x86 long double reaches 1e4932;
    11.5^300 overflows float64): sig_s, sig_t (doses, 4) [1/m]; terms [(c (4,), L)]; q the hero
    dose's probabilities (None: uniform)."""
    sig_s, sig_t = np.asarray(sig_s, np.longdouble), np.asarray(sig_t, np.longdouble)
    terms = [(np.asarray(c, np.longdouble), np.longdouble(L)) for c, L in terms]
    N = sig_s.shape[0]
    q = np.full(N, 1.0 / N, np.longdouble) if q is None else np.asarray(q, np.longdouble)
    den = sum(np.sum(q[:, None] * c[None, :] * sig_t ** n * np.exp(-sig_t * L)) for c, L in terms) / 4
    return (sig_s ** n * np.exp(-sig_t * np.longdouble(L_f)) / den).astype(np.float64)


@pytest.mark.parametrize("n", [0, 1, 7, 50, 120, 300])
def test_log_space_weights_match_direct_products(jit, n):
    if np.finfo(np.longdouble).maxexp < 2000:
        pytest.skip("needs an extended-precision long double for the reference products")
    """(c_d / c_j)^n spans 1e-230 .. 1e230 here: float32 products overflow near n = 50, the
    log-space weights match float64 products to 1e-4 wherever they are above 1e-30, with uniform
    and with the object's hero-dose probabilities."""
    from simscatter.render.tank import HERO_DOSE_PROFILES, dose_mix, hero_dose_probs
    mi, dr = jit.mi, jit.dr
    rng = np.random.default_rng(n)
    conc = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])          # 10-60 ml
    k_s = np.array([1.9, 1.4, 1.1, 0.8])                      # per wavelength, 1/m per unit
    a_w = np.array([0.01, 0.05, 0.3, 2.6])
    sig_s = conc[:, None] * k_s[None, :]
    sig_t = sig_s + a_w[None, :] + 0.02 * conc[:, None]
    assert (sig_t.max() / sig_t.min()) ** 300 > 1e38          # direct float32 would overflow
    US = mi.UnpolarizedSpectrum
    doses = [(dr.log(US(*map(float, s))), US(*map(float, s)), dr.log(US(*map(float, t))), US(*map(float, t)))
             for s, t in zip(sig_s, sig_t)]
    for L_f, q in itertools.product((0.3, n / 4.0 + 0.2, 2.0 * n / sig_t.mean() + 0.1),   # the vertex 0.2 m before
                                    (None, hero_dose_probs(range(6), HERO_DOSE_PROFILES["object"]))):
        L_v = L_f - 0.2
        c1, c2 = rng.uniform(0.2, 3.0, 4), rng.uniform(0.0, 50.0, 4)
        terms = [(US(*map(float, c1)), mi.Float(L_f)), (US(*map(float, c2)), mi.Float(L_v))]
        W = dose_mix(dr, mi.Float(float(n)), mi.Float(L_f), doses, terms, q)
        got = np.array([[np.array(w[k])[0] for k in range(4)] for w in W])
        want = _direct(n, L_f, sig_s, sig_t, [(c1, L_f), (c2, L_v)], q)
        assert np.all(np.isfinite(got))
        big = want > 1e-30
        assert big.sum() >= 1
        np.testing.assert_allclose(got[big], want[big], rtol=1e-4)
        assert np.all(got[~big] < 1e-28)


@pytest.mark.parametrize("n", [2, 3, 6])
def test_hero_dose_is_drawn_with_its_probabilities(jit, n):
    """pick_dose draws each dose with hero_dose_probs' probability (chi-square, 200,000 draws, both
    regions); the probabilities go by the doses' ranks, so a series listed in another order gets
    them permuted; the ends get more than the middle, the object's top end and the backdrop's
    bottom end the most."""
    from scipy.stats import chisquare

    from simscatter.render.tank import HERO_DOSE_PROFILES, hero_dose_probs, pick_dose
    mi, dr = jit.mi, jit.dr
    u = np.random.default_rng(n).random(200_000)
    for region, profile in HERO_DOSE_PROFILES.items():
        q = hero_dose_probs(range(n), profile)
        assert sum(q) == pytest.approx(1.0) and min(q) > 0.02
        counts = np.bincount(np.array(pick_dose(dr, mi, mi.Float(u), q)), minlength=n)
        assert counts.size == n
        assert chisquare(counts, np.array(q) * u.size).pvalue > 1e-3, (region, counts, q)
        perm = [2, 0, 1, 5, 4, 3][:n] if n == 6 else list(range(n))[::-1]
        assert hero_dose_probs(perm, profile) == pytest.approx([q[r] for r in perm])
        if n == 6:
            assert q[0] > q[2] and q[5] > q[3]
    obj, bd = (hero_dose_probs(range(n), p) for p in (HERO_DOSE_PROFILES["object"], HERO_DOSE_PROFILES["backdrop"]))
    assert obj[-1] > obj[0] and bd[0] > bd[-1]
    assert hero_dose_probs([0], HERO_DOSE_PROFILES["object"]) == [1.0]
    with pytest.raises(ValueError, match="permutation"):
        hero_dose_probs([0, 0, 1], HERO_DOSE_PROFILES["object"])


def test_a_pass_takes_the_uniform_mixture_when_it_will_be_denoised(jit):
    """The hero dose by region lowers each region's worst dose at the other doses' cost, which
    OIDN's output shows (docs/experiments.md): a denoised scene's pass draws it uniformly, an
    undenoised one by region; the integrator refuses another name."""
    from simscatter.config import load_scene
    from simscatter.render.scene import register_plugins
    from simscatter.render.tank import dose_mixture
    mi = jit.mi
    register_plugins()
    spec = load_scene(data_dir("scenes") / "mus_polar3d.toml")
    assert spec.render.denoise != "off" and dose_mixture(spec) == "uniform"
    assert dose_mixture(spec.with_overrides({"render.quality": "reference"})) == "regions"
    assert dose_mixture(spec.with_overrides({"render.denoise": "off"})) == "regions"
    with pytest.raises(Exception, match="dose_mixture must be one of"):
        mi.load_dict({"type": "simscatter_tank", "dose_mixture": "balanced"})


def _quick(**overrides):
    from simscatter.config import load_scene
    return load_scene(data_dir("scenes") / "quick.toml").with_overrides(overrides)


def test_one_dose_pass_equals_the_single_dose_render(jit):
    """The same paths (a one-dose pass draws no hero dose): equal to float rounding."""
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    spec = _quick(**{"render.width_px": 32, "render.height_px": 27})
    shot = Shot(spec, load_material(spec.object.material), "front", 30.0)
    single = shot.render(shot.scene(spp=16), 5, 16)
    series = shot.render_series(shot.series_scene([30.0], spp=16), 5, 16)
    assert series.shape == (1,) + single.shape
    close = np.isclose(series[0], single, rtol=1e-4, atol=1e-7)
    assert close.mean() > 0.999, close.mean()
    assert abs(series[0][..., 0].mean() / single[..., 0].mean() - 1) < 1e-4


def _matched_tank(spec_over, mediums, spp):
    """Index-matched walls, uniform environment of radiance 1, no object or backdrop, the series'
    integrator over ``mediums``: the scene of the furnace and Beer-Lambert checks."""
    from simscatter.materials import load_material
    from simscatter.render.scene import AIR_IOR, BACKDROP_ID, load, scene_dict, tank_integrator
    from simscatter.render.tank import dose_props
    spec = _quick(**{"tank.glass_ior": AIR_IOR, "tank.water_ior": AIR_IOR, "lighting.radiance": 1.0,
                     "lighting.ceiling_radiance": 0.0, "render.width_px": 24, "render.height_px": 20, **spec_over})
    phase_medium = next(m for m in mediums if m.phase_table is not None)
    d = scene_dict(spec, load_material(spec.object.material), phase_medium, spp=spp)
    d.pop(BACKDROP_ID)
    d["integrator"] = tank_integrator(spec, dose_props(mediums))
    return spec, load(d)


def _const_medium(base, sigma_t, albedo):
    n = len(base.wavelength_nm)
    return dataclasses.replace(base, sigma_t_per_m=(float(sigma_t),) * n,
                               sigma_s_per_m=(float(sigma_t * albedo),) * n,
                               sigma_a_per_m=(float(sigma_t * (1 - albedo)),) * n)


def test_white_furnace_with_several_doses_per_pass(jit):
    """Non-absorbing water at sigma_t 2, 8 and 20 /m with the Mie phase matrix, in one pass:
    S0 = 1 and S1 = S2 = 0 at every dose."""
    from simscatter.medium import coefficients
    from simscatter.render.stokes import render_dose_series
    base = coefficients(_quick(), 60.0)
    _, scene = _matched_tank({}, [_const_medium(base, s, 1.0) for s in (2.0, 8.0, 20.0)], 64)
    s = render_dose_series(scene, seed=3, spp=64)
    assert s.shape[0] == 3
    for d in range(3):
        assert s[d][..., 0].mean() == pytest.approx(1.0, rel=0.01), d
        assert abs(s[d][..., 1].mean()) < 0.01 and abs(s[d][..., 2].mean()) < 0.01


def test_beer_lambert_with_several_doses_per_pass(jit):
    """Purely absorbing water at sigma_t 1, 3 and 6 /m in one pass (with a scattering 30 ml dose
    beside them): over the pixels that look through the water, the mean S0 of each dose is the mean
    of exp(-sigma_t l), l the length of each pixel's central camera ray in the water box (2%)."""
    from simscatter.medium import coefficients
    from simscatter.render.stokes import render_dose_series
    mi, dr = jit.mi, jit.dr
    base = coefficients(_quick(), 30.0)
    sig = np.array([1.0, 3.0, 6.0])
    spec, scene = _matched_tank({}, [base] + [_const_medium(base, s, 0.0) for s in sig], 256)
    s = render_dose_series(scene, seed=4, spp=256)[1:, ..., 0]
    h, w = s.shape[1:]
    v, u = np.meshgrid((np.arange(h) + 0.5) / h, (np.arange(w) + 0.5) / w, indexing="ij")
    ray, _ = scene.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(u.ravel(), v.ravel()), mi.Point2f(0.5, 0.5))
    o, d = np.array(ray.o).T, np.array(ray.d).T
    half = np.array([spec.tank.inner_width_m, spec.tank.inner_height_m, spec.tank.inner_depth_m]) / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (-half - o) / d, (half - o) / d
    ell = np.clip(np.maximum(t1, t2).min(1) - np.minimum(t1, t2).max(1), 0, None)
    ell = ell.reshape(h, w)
    water = ell > 0.05
    assert water.mean() > 0.5
    for i in range(3):
        assert s[i][water].mean() == pytest.approx(np.exp(-sig[i] * ell[water]).mean(), rel=0.02), sig[i]
    assert np.all(s[:, ~water] > 0.99)


@pytest.mark.slow
@pytest.mark.parametrize("mixture", ["regions", "uniform"])
def test_each_dose_of_a_pass_is_unbiased_against_its_own_render(jit, mixture):
    """Default rig (vase, resin, panel and room light), 32x27 px, doses 10-60 ml in one pass, the
    hero dose by region and uniform: each dose's S0, S1, S2 means over the object, the backdrop and
    the frame within 3 standard errors of that dose's own render, and the per-pixel z-scores of S0
    spread about 1."""
    from simscatter.config import load_scene
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    spec = load_scene(data_dir("scenes") / "mus_polar3d.toml").with_overrides({
        "camera.noise": "off", "render.width_px": 32, "render.height_px": 27, "render.sampler": "independent"})
    mat = load_material(spec.object.material)
    doses = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    k, spp = 5, 48
    shot = Shot(spec, mat, "front", 30.0)
    scene = shot.series_scene(doses, spp=spp, mixture=mixture)
    a = np.stack([shot.render_series(scene, seed, spp) for seed in range(10, 10 + k)], axis=1)  # (dose, seed, ...)
    mask = shot.trace(shot.scene(albedo=False, spp=1)).mask
    assert 0.05 < mask.mean() < 0.5
    for i, dose in enumerate(doses):
        one = Shot(spec, mat, "front", dose)
        sc = one.scene(spp=spp)
        b = np.stack([one.render(sc, seed, spp) for seed in range(100, 100 + k)])
        for region in (mask, ~mask, np.ones_like(mask)):
            for c in range(3):
                ma, mb = a[i][..., c].mean(0)[region], b[..., c].mean(0)[region]
                va, vb = a[i][..., c].var(0, ddof=1)[region] / k, b[..., c].var(0, ddof=1)[region] / k
                se = np.sqrt(va.sum() + vb.sum()) / region.sum()
                assert abs(ma.mean() - mb.mean()) < 3 * se + 1e-6, (dose, c, ma.mean(), mb.mean(), se)
        z = (a[i][..., 0].mean(0) - b[..., 0].mean(0)) / np.sqrt(
            a[i][..., 0].var(0, ddof=1) / k + b[..., 0].var(0, ddof=1) / k)
        spread = 1.4826 * np.median(np.abs(z - np.median(z)))
        assert 0.7 < spread < 1.4, (dose, spread)


def test_phase_groups(jit):
    """Intralipid (no host-index offset): every turbid dose in one group, clean water in none; a
    milk's host index moves with the dose, so its doses split where the rounded index changes."""
    from simscatter.medium import phase_groups
    spec = _quick()
    assert phase_groups(spec, [0, 10, 30, 60]) == [[10.0, 30.0, 60.0]]
    milk = phase_groups(spec.with_overrides({"medium.stock": "whole_milk"}), [10, 20, 30, 40, 50, 60])
    assert sum(len(g) for g in milk) == 6 and len(milk) >= 2
    with pytest.raises(Exception, match="separate passes"):
        from simscatter.materials import load_material
        from simscatter.simulate import Shot
        Shot(spec, load_material(spec.object.material), "front", 0.0).series_scene([0.0])


# --- the commands ------------------------------------------------------------------------------

TINY = ["--width", "16", "--height", "14", "--spp", "4"]


def _sidecars(out):
    import json
    return {p.stem: json.loads(p.read_text()) for p in sorted((out / "MuS-Polar3D_Mat").glob("*.json"))}


def test_render_several_doses_in_one_pass(jit, tmp_path, cli):
    """``render --dose-ml 10,30,60``: one sample per dose from one pass, the clean reference once;
    the sidecars name the pass, its doses and seed; each dose's image differs from the others."""
    scene = str(data_dir("scenes") / "quick.toml")
    r = cli(["render", "--scene", scene, "--dose-ml", "10,30,60", "--seed", "7", "--out", str(tmp_path / "o")] + TINY)
    assert r.exit_code == 0, r.output
    cars = _sidecars(tmp_path / "o")
    turbid = {n: m for n, m in cars.items() if m["dose_ml"] > 0}
    assert len(cars) == 4 and len(turbid) == 3
    assert sorted(m["dose_ml"] for m in turbid.values()) == [10.0, 30.0, 60.0]
    for m in turbid.values():
        assert m["series_pass"]["doses_ml"] == [10.0, 30.0, 60.0] and m["series_pass"]["seed"] == 7 and m["seed"] == 7
        assert "correlated" in m["series_pass"]["note"]
    assert "series_pass" not in next(m for m in cars.values() if m["dose_ml"] == 0)
    import scipy.io
    imgs = [scipy.io.loadmat(tmp_path / "o" / "MuS-Polar3D_Mat" / f"{n}.mat")["images"] for n in sorted(turbid)]
    assert not np.array_equal(imgs[0], imgs[1]) and not np.array_equal(imgs[1], imgs[2])
    bad = cli(["render", "--scene", scene, "--dose-ml", "10,30", "--index", "2", "--out", str(tmp_path / "b")] + TINY)
    assert bad.exit_code == 2 and "--index" in bad.output and not (tmp_path / "b").exists()


def test_sweep_shares_a_pass_by_default_and_resumes_byte_identical(jit, tmp_path, cli):
    """A sweep renders an object-view's turbid doses in one pass (``--doses-per-pass 1``: each its
    own, as before); a deleted sample is rendered again with the same bytes (the whole pass reruns,
    only the missing sample lands); ``--independent-doses`` refuses a shared pass."""
    scene = str(data_dir("scenes") / "quick.toml")
    base = ["sweep", "--scene", scene, "--objects", "sphere", "--views", "front", "--doses", "0,10,30"] + TINY
    assert cli(base + ["--out", str(tmp_path / "a")]).exit_code == 0
    cars = _sidecars(tmp_path / "a")
    shared = [m for m in cars.values() if "series_pass" in m]
    assert len(shared) == 2 and all(m["series_pass"]["doses_ml"] == [10.0, 30.0] for m in shared)
    assert cli(base + ["--doses-per-pass", "1", "--out", str(tmp_path / "b")]).exit_code == 0
    assert not any("series_pass" in m for m in _sidecars(tmp_path / "b").values())
    mat = tmp_path / "a" / "MuS-Polar3D_Mat"
    victim = sorted(n for n, m in cars.items() if m["dose_ml"] == 30.0)[0]
    before = (mat / f"{victim}.mat").read_bytes()
    (mat / f"{victim}.mat").unlink()
    r = cli(base + ["--out", str(tmp_path / "a")])
    assert r.exit_code == 0 and "1 rendered by this run" in r.output, r.output
    assert (mat / f"{victim}.mat").read_bytes() == before
    bad = cli(base + ["--independent-doses", "--doses-per-pass", "2", "--out", str(tmp_path / "c")])
    assert bad.exit_code == 2 and "--doses-per-pass 1" in bad.output


def test_pretrain_several_doses_per_configuration(jit, tmp_path, cli):
    """``pretrain --count 4 --doses-per-config 2``: two drawn configurations, each a clean capture and
    two doses (k = 1, 2 by increasing dose) from one pass; a count it does not divide is refused."""
    scene = str(data_dir("scenes") / "quick.toml")
    r = cli(["pretrain", "--scene", scene, "--objects", "sphere", "--count", "4", "--doses-per-config", "2",
              "--out", str(tmp_path / "p")] + TINY)
    assert r.exit_code == 0, r.output
    cars = _sidecars(tmp_path / "p")
    assert len(cars) == 6
    configs = {}
    for m in cars.values():
        configs.setdefault(m["object"], []).append(m)
    assert len(configs) == 2
    for ms in configs.values():
        ms = sorted(ms, key=lambda m: m["dose_index"])
        assert [m["dose_index"] for m in ms] == [0, 1, 2] and ms[0]["dose_ml"] == 0 < ms[1]["dose_ml"] < ms[2]["dose_ml"]
        assert ms[1]["series_pass"]["doses_ml"] == [ms[1]["dose_ml"], ms[2]["dose_ml"]]
    bad = cli(["pretrain", "--scene", scene, "--objects", "sphere", "--count", "3", "--doses-per-config", "2",
                "--out", str(tmp_path / "q")] + TINY)
    assert bad.exit_code == 2 and "divide" in bad.output and not (tmp_path / "q").exists()


def test_a_second_pass_with_other_doses_pose_and_seed_compiles_no_kernel(jit):
    """The doses' coefficients reach the kernel as device arrays, not literals: after one pass, a pass
    over three other doses, another view, yaw and seed launches only kernels already compiled
    (Dr.Jit's kernel history; the first scene is released first, as captures do: every live phase
    function instance is part of a kernel's dispatch)."""
    import gc
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    mi, dr = jit.mi, jit.dr
    spec = _quick(**{"render.width_px": 16, "render.height_px": 14})
    mat = load_material(spec.object.material)

    def launch(spec, view, doses, seed):
        shot = Shot(spec, mat, view, doses[0])
        scene = shot.series_scene(doses, spp=4)
        dr.kernel_history()                       # clears it
        shot.render_series(scene, seed, 4)
        hist = dr.kernel_history()
        del scene
        gc.collect()
        return hist

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        first = launch(spec, "front", [10.0, 30.0, 60.0], 1)
        second = launch(spec.with_overrides({"object.yaw_deg": 33.0}), "left", [20.0, 40.0, 50.0], 5)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert len(second) > 0 and len(first) > 0
    assert [k for k in second if not k.get("cache_hit", True)] == []
