"""The polarized phase functions: tables, sampling (chi-square), single-scattering polarization in a
render against -S12/S11, Rayleigh's closed form, energy (white furnace), and tabphase agreement."""
import os
import subprocess
import sys

import numpy as np
import pytest

from simscatter.render.scene import register_plugins

from simscatter import optics
from simscatter.render import phase

MU = np.linspace(-1.0, 1.0, 2049)
ANGLES = np.degrees(np.arccos(MU[::-1]))


def _table(stock, wavelengths=(550.0,), dist=None):
    if dist is not None:  # a bare size distribution of oil droplets in water (Mie)
        r = optics.polydisperse_mie(1.47 + 0j, 1.334, dist, list(wavelengths), ANGLES)
        return phase.PhaseTable(wavelengths, MU, np.stack([r.s11, r.s12, r.s33, r.s34], -1)[:, ::-1])
    return phase.PhaseTable.from_optics(optics.stock_optics(stock, list(wavelengths), ANGLES))


@pytest.fixture(scope="module")
def il20():
    return _table("intralipid20")


def test_table_is_normalised_and_keeps_the_optics(il20):
    wl = np.arange(400.0, 801.0, 50.0)
    mo = optics.stock_optics("intralipid20", wl, ANGLES)
    t = phase.PhaseTable.from_optics(mo)
    assert 2 * np.pi * np.trapezoid(t.s[..., 0], t.mu, axis=1) == pytest.approx(1.0, abs=1e-12)
    assert t.g == pytest.approx(mo.g, rel=1e-4)
    assert t.single_scatter_dolp(0.0)[:, 0] == pytest.approx(mo.single_scatter_dolp(90.0)[:, 0], abs=1e-6)
    # the alias tables reproduce the interval masses exactly
    al = phase._alias_tables(t.s[..., 0])
    n = al.shape[1]
    for row, tab in zip(t.s[..., 0], al):
        mass = 0.5 * (row[1:] + row[:-1])
        rec = tab[:, 0] / n
        np.add.at(rec, tab[:, 1].astype(int), (1.0 - tab[:, 0]) / n)
        assert rec == pytest.approx(mass / mass.sum(), abs=1e-12)


@pytest.mark.parametrize("bad,msg", [
    (dict(wavelength_nm=[500.0, 510.0, 530.0]), "regular"),
    (dict(mu=np.linspace(0.0, 1.0, 5)), "mu must be"),
    (dict(s=np.full((1, 5, 4), np.nan)), "finite"),
])
def test_bad_tables_are_refused(bad, msg):
    args = dict(wavelength_nm=[550.0], mu=np.linspace(-1, 1, 5), s=np.ones((1, 5, 4)))
    if "wavelength_nm" in bad:
        args["s"] = np.ones((3, 5, 4))
    args.update(bad)
    with pytest.raises(ValueError, match=msg):
        phase.PhaseTable(**args)


def _mi(variant):
    import drjit as dr
    import mitsuba as mi
    register_plugins()
    return dr, mi


def _directions(mi, rng, n):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v, mi.Vector3f(v.T.astype(np.float32))


def _interaction(dr, mi, wi, wavelength_nm, n):
    mei = dr.zeros(mi.MediumInteraction3f, n)
    mei.wi = wi
    mei.sh_frame = mi.Frame3f(wi)
    mei.wavelengths = mi.UnpolarizedSpectrum(*[mi.Float(np.full(n, w, np.float32)) for w in wavelength_nm])
    return mei


def test_basis_rotation_equals_mitsubas(variant):
    """The hand-expanded rotation equals mueller.rotate_mueller_basis applied to F."""
    dr, mi = _mi(variant)
    rng = np.random.default_rng(3)
    n = 64
    _, d_in = _directions(mi, rng, n)
    _, d_out = _directions(mi, rng, n)
    e = [mi.UnpolarizedSpectrum(mi.Float(rng.uniform(-1, 1, n).astype(np.float32))) for _ in range(4)]
    s11 = mi.UnpolarizedSpectrum(mi.Float(np.full(n, 1.5, np.float32)))
    ours = phase._world_matrix(mi, dr, s11, e[1], e[2], e[3], d_in, d_out, False)
    F = dr.zeros(mi.Spectrum, n)
    F[0, 0] = F[1, 1] = s11
    F[0, 1] = F[1, 0] = e[1]
    F[2, 2] = F[3, 3] = e[2]
    F[2, 3] = e[3]
    F[3, 2] = -e[3]
    nrm = dr.normalize(dr.cross(d_in, d_out))
    ref = mi.mueller.rotate_mueller_basis(F, d_in, dr.normalize(dr.cross(nrm, d_in)), mi.mueller.stokes_basis(d_in),
                                          d_out, dr.normalize(dr.cross(nrm, d_out)), mi.mueller.stokes_basis(d_out))
    assert np.allclose(np.array(ours), np.array(ref), atol=2e-5)


@pytest.mark.slow
def test_eval_matches_the_table_at_the_path_wavelengths(variant):
    """Every channel reads its own wavelength: bilinear in (wavelength, mu)."""
    dr, mi = _mi(variant)
    wl = np.arange(400.0, 801.0, 10.0)
    t = _table("intralipid20", wl)
    pf = mi.load_dict(phase.mie_props(t))
    rng = np.random.default_rng(5)
    n = 200
    wi_np, wi = _directions(mi, rng, n)
    wo_np, wo = _directions(mi, rng, n)
    lam = (433.0, 501.0, 612.4, 777.7)
    M, pdf = pf.eval_pdf(mi.PhaseFunctionContext(), _interaction(dr, mi, wi, lam, n), wo)
    M = np.array(M)  # (4, 4, 4 channels, n)
    mu = -np.sum(wi_np * wo_np, axis=1)
    for c, w in enumerate(lam):
        j = int((w - 400.0) // 10.0)
        f = (w - wl[j]) / 10.0
        el = [(1 - f) * np.interp(mu, t.mu, t.s[j, :, e]) + f * np.interp(mu, t.mu, t.s[j + 1, :, e]) for e in range(4)]
        assert M[0, 0, c] == pytest.approx(el[0], rel=2e-4)
        # rotations leave S0 -> S0 alone and keep the degree of polarization of unpolarized light
        dop = np.hypot(M[1, 0, c], M[2, 0, c]) / M[0, 0, c]
        assert dop == pytest.approx(np.abs(el[1]) / el[0], abs=2e-4)
    assert np.array(pdf) == pytest.approx(M[0, 0, 0], rel=1e-6)  # sampled along the first wavelength


def _chi2(variant, props, wavelength_nm, wi=(0.3, -0.2, 0.932737905)):
    dr, mi = _mi(variant)
    from mitsuba.chi2 import ChiSquareTest, SphericalDomain
    pf = mi.load_dict(props)
    ctx = mi.PhaseFunctionContext()

    def mei(n):
        w = dr.normalize(mi.Vector3f(*[dr.full(mi.Float, c, n) for c in wi]))
        return _interaction(dr, mi, w, [wavelength_nm] * 4, n)

    def sample(s):
        n = dr.width(s)
        wo, w, pdf = pf.sample(ctx, mei(n), s[0], mi.Point2f(s[1], s[2]))
        return wo, dr.select(pdf > 0, 1.0, 0.0)

    def pdf(wo):
        return pf.eval_pdf(ctx, mei(dr.width(wo)), wo)[1]

    test = ChiSquareTest(domain=SphericalDomain(), sample_func=sample, pdf_func=pdf, sample_dim=3,
                         res=201, ires=32, sample_count=400_000)
    assert test.run(), test.messages


def test_sampling_inverts_the_density_inside_each_interval(variant, il20):
    """Sub-bin check the histogram cannot see: inside its mu interval, a sample sits where the
    linear density's cumulative share equals the uniform it was drawn from."""
    dr, mi = _mi(variant)
    pf = mi.load_dict(phase.mie_props(il20))
    n = 20000
    rng = np.random.default_rng(2)
    u, w = rng.random(n), rng.random(n)
    z = dr.zeros(mi.Float, n)
    mei = _interaction(dr, mi, mi.Vector3f(z, z, z + 1.0), [550.0] * 4, n)
    wo, weight, pdf = pf.sample(mi.PhaseFunctionContext(), mei, mi.Float(w.astype(np.float32)),
                                mi.Point2f(mi.Float(u.astype(np.float32)), dr.full(mi.Float, 0.25, n)))
    mu = -np.array(wo)[2].astype(np.float64)
    y = il20.s[0, :, 0]
    h = il20.mu[1] - il20.mu[0]
    k = np.clip(np.floor((mu + 1.0) / h).astype(int), 0, len(y) - 2)
    x = mu - il20.mu[k]
    share = (y[k] * x + (y[k + 1] - y[k]) * x * x / (2 * h)) / (0.5 * h * (y[k] + y[k + 1]))
    inside = (x > 1e-5 * h) & (x < (1 - 1e-5) * h)   # float32 mu cannot place the ends better
    assert inside.mean() > 0.99
    assert np.abs(share - w)[inside].max() < 2e-3
    assert np.array(weight)[0, 0, 0] == pytest.approx(1.0, abs=1e-4)  # value / pdf = 1 at the first wavelength


@pytest.mark.slow
def test_chi2_forward_peaked_milk(variant):
    t = _table("whole_milk", (500.0, 600.0))
    assert t.g.min() > 0.9
    _chi2(variant, phase.mie_props(t), 555.0)


def test_chi2_near_isotropic_small_droplets(variant):
    t = _table(None, (500.0, 600.0), dist=optics.LogNormal(0.05, 1.3))
    assert np.abs(t.g).max() < 0.05
    _chi2(variant, phase.mie_props(t), 523.0)


def test_chi2_rayleigh(variant):
    _chi2(variant, {"type": phase.RAYLEIGH_PLUGIN}, 550.0, wi=(0.0, 0.6, -0.8))


# ----------------------------------------------------------------------------------------------
# Renders: an orthographic camera at +z looking down -z, a collimated beam, a medium cube.

def _beam_scene(mi, phase_props, theta_deg, sigma_t=0.02, albedo=1.0, max_depth=2, spp=64, res=8,
                light=None):
    T = mi.ScalarTransform4f
    th = np.radians(theta_deg)
    d = {"type": "scene",
         "integrator": {"type": "stokes", "integrator": {"type": "volpath", "max_depth": max_depth}},
         "sensor": {"type": "orthographic",
                    "to_world": T().look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]) @ T().scale([0.5, 0.5, 1]),
                    "film": {"type": "hdrfilm", "width": res, "height": res, "rfilter": {"type": "box"}},
                    "sampler": {"type": "independent", "sample_count": spp}},
         "medium": {"type": "cube", "bsdf": {"type": "null"},
                    "interior": {"type": "homogeneous", "sigma_t": {"type": "spectrum", "value": sigma_t},
                                 "albedo": {"type": "spectrum", "value": albedo}, "phase": phase_props}}}
    # the beam travels along (sin th, 0, cos th): scattered towards the camera (+z) by theta
    d["light"] = light or {"type": "directional", "direction": [float(np.sin(th)), 0.0, float(np.cos(th))],
                           "irradiance": {"type": "spectrum", "value": 1.0}}
    return mi.load_dict(d)


def _mean_stokes(mi, scene, seed=1):
    from simscatter.render.stokes import render_stokes
    return render_stokes(scene, seed).reshape(-1, 4).mean(0)


@pytest.mark.parametrize("theta", [60.0, 90.0, 120.0, 150.0])
def test_single_scattering_dop_is_minus_s12_over_s11(variant, il20, theta):
    dr, mi = _mi(variant)
    S = _mean_stokes(mi, _beam_scene(mi, phase.mie_props(il20), theta))
    expected = float(il20.single_scatter_dolp(np.cos(np.radians(theta)))[0, 0])
    assert expected > 0.1
    assert np.hypot(S[1], S[2]) / S[0] == pytest.approx(expected, abs=0.02)
    # S12 < 0: polarized perpendicular to the scattering plane (x-z), i.e. along image y: S1 < 0
    assert S[1] < 0 and abs(S[2]) < 0.01 * abs(S[1])
    # full transport in an optically thin cube: multiple scattering barely depolarizes it
    S = _mean_stokes(mi, _beam_scene(mi, phase.mie_props(il20), theta, sigma_t=0.002, max_depth=-1))
    assert np.hypot(S[1], S[2]) / S[0] == pytest.approx(expected, abs=0.02)


def test_hg_and_depolarized_mie_do_not_polarize(variant, il20):
    dr, mi = _mi(variant)
    for props in ({"type": "hg", "g": 0.7}, phase.mie_props(il20, depolarize=True)):
        S = _mean_stokes(mi, _beam_scene(mi, props, 90.0))
        assert np.hypot(S[1], S[2]) / S[0] < 1e-4


def test_rayleigh_dop_is_one_at_90_degrees(variant):
    dr, mi = _mi(variant)
    S = _mean_stokes(mi, _beam_scene(mi, {"type": phase.RAYLEIGH_PLUGIN}, 90.0))
    assert np.hypot(S[1], S[2]) / S[0] == pytest.approx(1.0, abs=0.02)
    S = _mean_stokes(mi, _beam_scene(mi, {"type": phase.RAYLEIGH_PLUGIN}, 60.0))
    assert np.hypot(S[1], S[2]) / S[0] == pytest.approx(0.75 / 1.25, abs=0.02)  # sin^2 / (1 + cos^2)


@pytest.mark.parametrize("theta", [90.0, 50.0])
def test_rayleigh_polarized_beam_closed_form(variant, theta):
    """Linear polarization parallel to the scattering plane leaves with I = 2K cos^2(theta), i.e. is
    extinguished at 90 deg; perpendicular leaves with I = 2K, fully polarized perpendicular."""
    dr, mi = _mi(variant)
    pf = mi.load_dict({"type": phase.RAYLEIGH_PLUGIN})
    rng = np.random.default_rng(11)
    n = 32
    d_in_np, _ = _directions(mi, rng, n)
    helper = np.cross(d_in_np, rng.normal(size=(n, 3)))
    helper /= np.linalg.norm(helper, axis=1, keepdims=True)          # perpendicular to d_in
    th = np.radians(theta)
    d_out_np = np.cos(th) * d_in_np + np.sin(th) * np.cross(helper, d_in_np)
    n_perp = np.cross(d_in_np, d_out_np)
    n_perp /= np.linalg.norm(n_perp, axis=1, keepdims=True)
    e_par = np.cross(n_perp, d_in_np)
    v = lambda a: mi.Vector3f(a.T.astype(np.float32))  # noqa: E731
    wi, wo = v(d_out_np), v(-d_in_np)       # light arrives along -wo = d_in, leaves along wi = d_out
    M, _ = pf.eval_pdf(mi.PhaseFunctionContext(), _interaction(dr, mi, wi, [550.0] * 4, n), wo)
    M = np.array(M)[:, :, 0, :]             # (4, 4, n), one channel
    basis_in = np.array(mi.mueller.stokes_basis(v(d_in_np))).T
    basis_out = np.array(mi.mueller.stokes_basis(wi)).T
    K = 3.0 / (16.0 * np.pi)

    def stokes_along(axis, basis, d):  # linear polarization along ``axis`` in Mitsuba's basis of d
        psi = np.arctan2(np.sum(np.cross(basis, axis) * d, axis=1), np.sum(basis * axis, axis=1))
        return np.stack([np.ones(n), np.cos(2 * psi), np.sin(2 * psi), np.zeros(n)])

    for axis, intensity in ((e_par, 2 * K * np.cos(th) ** 2), (n_perp, 2 * K)):
        out = np.einsum("ijn,jn->in", M, stokes_along(axis, basis_in, d_in_np))
        assert out[0] == pytest.approx(intensity, abs=1e-5)
    out = np.einsum("ijn,jn->in", M, stokes_along(n_perp, basis_in, d_in_np))
    assert out[1:3] == pytest.approx(2 * K * stokes_along(n_perp, basis_out, d_out_np)[1:3], abs=1e-5)


def test_white_furnace_conserves_energy(variant):
    """Albedo 1 inside a uniform environment: every pixel sees the environment's radiance, unpolarized."""
    dr, mi = _mi(variant)
    t = _table("intralipid20", np.arange(400.0, 801.0, 50.0))
    env = {"type": "constant", "radiance": {"type": "spectrum", "value": 1.0}}
    ref = _mean_stokes(mi, _beam_scene(mi, {"type": "isotropic"}, 0.0, sigma_t=1e-6, max_depth=-1, light=env))
    for props in (phase.mie_props(t), {"type": phase.RAYLEIGH_PLUGIN}):
        # optical depth 2 across the cube; deeper, the Mueller-matrix path weights get heavy tails
        S = _mean_stokes(mi, _beam_scene(mi, props, 0.0, sigma_t=1.0, max_depth=-1, spp=1024, light=env))
        assert S[0] == pytest.approx(ref[0], rel=0.01)
        assert abs(S[1]) < 0.01 * S[0] and abs(S[2]) < 0.01 * S[0]


@pytest.mark.slow
def test_depolarized_mie_renders_what_tabphase_renders(variant, il20):
    """Same table: the unpolarized plugin and Mitsuba's tabphase render the same S0 with multiple
    scattering (side-lit cube, optical depth 2, albedo 0.9), pixel by pixel within the noise. They
    sample differently (alias vs inverse CDF), so the agreement is statistical, not bitwise."""
    dr, mi = _mi(variant)
    from simscatter.render.stokes import render_stokes
    values = ", ".join(f"{v:.9g}" for v in il20.s[0, :, 0])
    kw = dict(sigma_t=1.0, albedo=0.9, max_depth=-1, spp=4096, res=8)
    ours = _beam_scene(mi, phase.mie_props(il20, depolarize=True), 90.0, **kw)
    theirs = _beam_scene(mi, {"type": "tabphase", "values": values}, 90.0, **kw)
    a, a2, b = render_stokes(ours, 3)[..., 0], render_stokes(ours, 4)[..., 0], render_stokes(theirs, 3)[..., 0]
    noise = np.std(a - a2)          # per-pixel std of a difference of two independent renders
    assert a.mean() > 0 and abs(a.mean() - b.mean()) < 4 * noise / np.sqrt(a.size)
    assert np.std(a - b) < 1.6 * noise  # the ratio of two 64-pixel std estimates scatters by ~20%
    # and it is not a vacuous check: a different phase function is far outside that noise
    hg = render_stokes(_beam_scene(mi, {"type": "hg", "g": 0.3}, 90.0, **kw), 3)[..., 0]
    assert abs(hg.mean() - b.mean()) > 10 * noise / np.sqrt(a.size)


@pytest.mark.slow
def test_scalar_variant_plugin_agrees(variant, il20):
    """The plugins also load and evaluate in the scalar variant (one Python call per lane)."""
    code = """
import numpy as np, drjit as dr, mitsuba as mi
mi.set_variant("scalar_spectral_polarized")
from simscatter import optics
from simscatter.render import phase
from simscatter.render.plugins import register
register()
mu = np.linspace(-1.0, 1.0, 2049)
table = phase.PhaseTable.from_optics(optics.stock_optics("intralipid20", [550.0], np.degrees(np.arccos(mu[::-1]))))
pf = mi.load_dict(phase.mie_props(table))
mei = dr.zeros(mi.MediumInteraction3f)
mei.wi = dr.normalize(mi.Vector3f(0.2, 0.3, 0.9)); mei.sh_frame = mi.Frame3f(mei.wi)
mei.wavelengths = mi.UnpolarizedSpectrum(550.0)
wo, w, pdf = pf.sample(mi.PhaseFunctionContext(), mei, 0.5, mi.Point2f(0.3, 0.7))
M, p2 = pf.eval_pdf(mi.PhaseFunctionContext(), mei, wo)
print(repr(float(-dr.dot(wo, mei.wi))), repr(float(pdf)), repr(float(p2)), repr(float(M[1, 0][0] / M[0, 0][0])))
"""
    env = {k: v for k, v in os.environ.items() if k != "SIMSCATTER_VARIANT"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stderr
    mu, pdf, pdf2, _ = (float(x) for x in r.stdout.split())
    assert pdf == pytest.approx(pdf2, rel=1e-5)
    assert pdf == pytest.approx(np.interp(mu, il20.mu, il20.s[0, :, 0]), rel=1e-4)


def _tank_backscatter(spec, dose_ml):
    """Mean Stokes vector of the object-free pixels of a tank render."""
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    shot = Shot(spec.with_overrides({"object.shape": "sphere"}), load_material("resin"), "front", dose_ml)
    scene = shot.scene(albedo=False)
    return shot.render(scene, 1)[~shot.trace(scene).mask].mean(0)


@pytest.mark.slow
def test_tank_veiling_light_is_polarized_by_mie_scattering(variant, quick_spec):
    """Under the rig's ceiling light the veiling light is partially polarized, horizontally (the
    scattering plane is vertical); hg leaves only the weak polarization of the glass and backdrop."""
    spec = quick_spec.with_overrides({"render.spp": 64, "render.width_px": 48, "render.height_px": 40})
    mie = _tank_backscatter(spec, 30.0)
    hg = _tank_backscatter(spec.with_overrides({"medium.phase": "hg"}), 30.0)
    dop = lambda s: np.hypot(s[1], s[2]) / s[0]  # noqa: E731
    assert mie[0] == pytest.approx(hg[0], rel=0.1)  # same g, same amount of veiling light
    assert dop(mie) > 0.12 and dop(hg) < 0.06, (dop(mie), dop(hg))
    assert abs(0.5 * np.degrees(np.arctan2(mie[2], mie[1]))) < 10.0  # AoLP ~ 0: horizontal
