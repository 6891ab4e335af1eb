"""Eq. 1 (simscatter.eq1): closed forms without Mitsuba, then against single-scatter renders."""
from types import SimpleNamespace

import numpy as np
import pytest

from simscatter import eq1
from simscatter.render.phase import PhaseTable

N_W, N_G, N_A = 1.3347, 1.525, 1.000277
RESPONSE = (np.array([500.0, 600.0]), np.array([1.0, 1.0]))


def _medium(table, sigma_s, sigma_a=0.0):
    wl = np.array([480.0, 620.0])
    table = PhaseTable(wl, table.mu, np.repeat(table.s[:1], 2, axis=0))
    return SimpleNamespace(phase_table=table, wavelength_nm=tuple(wl), sigma_s_per_m=(sigma_s, sigma_s),
                           sigma_t_per_m=np.array([sigma_s + sigma_a] * 2))


ISO = PhaseTable.from_function(lambda mu: np.full_like(mu, 1 / (4 * np.pi)))
RAYLEIGH = PhaseTable.from_function(lambda mu: 3 * (1 + mu ** 2) / (16 * np.pi), lambda mu: -3 * (1 - mu ** 2) / (16 * np.pi))


def _los(entry, direction, length):
    d = np.asarray(direction, float)
    return eq1.LineOfSight(np.atleast_2d(entry).astype(float), np.atleast_2d(d / np.linalg.norm(d)),
                           np.atleast_1d(float(length)), (1, 1))


def _eval(los, light, medium, nodes=64):
    k = eq1.SpectralKernel.build(medium, *RESPONSE, x_max_m=2.0)
    return eq1.evaluate_point(los, light, k, water_ior=N_W, glass_ior=N_G, air_ior=N_A, nodes=nodes)[0, 0]


def _wall_t_normal():
    r1 = ((N_W - N_G) / (N_W + N_G)) ** 2
    r2 = ((N_G - N_A) / (N_G + N_A)) ** 2
    return (1 - r1) * (1 - r2) * (N_A / N_W) ** 2


def test_isotropic_no_attenuation_closed_form():
    """sigma_s/(4 pi) I int ds / (h^2 + (s - s0)^2) = sigma_s I / (4 pi h) [atan((L - s0)/h) + atan(s0/h)],
    times the wall's normal-incidence transmittance and (n_air/n_water)^2."""
    sig, h, s0, L = 1e-6, 0.07, 0.1, 0.3
    los = _los([0, 0, 0.15], [0, 0, -1], L)
    light = eq1.PointLight((h, 0.0, 0.15 - s0), 2.0)
    S = _eval(los, light, _medium(ISO, sig))
    ref = sig * 2.0 / (4 * np.pi * h) * (np.arctan((L - s0) / h) + np.arctan(s0 / h)) * _wall_t_normal()
    assert S[0] == pytest.approx(ref, rel=1e-5)
    assert abs(S[1]) < 1e-9 * S[0] and abs(S[2]) < 1e-9 * S[0]


def _brute(entry, d, L, src, table, sig_s, sig_t, n=200001):
    """Dense trapezoid of sigma_s s11 I / r^2 exp(-sigma_t (r + s)) and the same with s12."""
    s = np.linspace(0.0, L, n)
    P = np.asarray(entry) + s[:, None] * np.asarray(d)
    v = P - np.asarray(src)
    r = np.linalg.norm(v, axis=1)
    mu = np.sum(v / r[:, None] * -np.asarray(d), axis=1)
    f = sig_s * np.exp(-sig_t * (r + s)) / r ** 2
    return (np.trapezoid(f * np.interp(mu, table.mu, table.s[0, :, 0]), s),
            np.trapezoid(f * np.interp(mu, table.mu, table.s[0, :, 1]), s))


@pytest.mark.parametrize("nodes", [16, 64])
def test_attenuated_rayleigh_against_dense_trapezoid(nodes):
    """Oblique ray, attenuation on both legs, a polarizing phase function: S0 and the polarized part
    against an independent dense quadrature (the wall factors on a normal ray are then exact)."""
    entry, d, L = np.array([0.0, 0.0, 0.15]), np.array([0.0, 0.0, -1.0]), 0.3
    src = (0.0, 0.09, 0.02)        # straight above the ray: scattering plane vertical
    sig_s, sig_a = 5.0, 0.5
    S = _eval(_los(entry, d, L), eq1.PointLight(src, 1.0), _medium(RAYLEIGH, sig_s, sig_a), nodes)
    i_ref, q_ref = _brute(entry, d, L, src, RAYLEIGH, sig_s, sig_s + sig_a)
    t = _wall_t_normal()
    assert S[0] == pytest.approx(i_ref * t, rel=2e-4)
    # s12 < 0: polarized perpendicular to the vertical scattering plane, i.e. horizontal: S1 > 0
    assert S[1] == pytest.approx(-q_ref * t, rel=2e-4) and S[1] > 0
    assert abs(S[2]) < 1e-6 * S[0]


def test_polarization_angle_follows_the_scattering_plane():
    """Light to the side: plane horizontal, polarization vertical (S1 < 0); light on the diagonal
    (up-right as the camera sees it, world +x +y): polarization along the other diagonal, S2 < 0."""
    los = _los([0, 0, 0.15], [0, 0, -1], 0.3)
    med = _medium(RAYLEIGH, 1.0)
    side = _eval(los, eq1.PointLight((0.09, 0.0, 0.0), 1.0), med)
    diag = _eval(los, eq1.PointLight((0.09 / np.sqrt(2), 0.09 / np.sqrt(2), 0.0), 1.0), med)
    assert side[1] < 0 and abs(side[2]) < 1e-6 * side[0]
    assert diag[2] < 0 and abs(diag[1]) < 1e-6 * diag[0]
    assert np.hypot(diag[1], diag[2]) == pytest.approx(abs(side[1]), rel=1e-6)   # same geometry, rotated


def test_wall_mueller_closed_forms():
    a, b, c = eq1.wall_mueller(np.array([1.0]), N_W, N_G, N_A)
    assert a[0] == pytest.approx(_wall_t_normal(), rel=1e-12) and b[0] == pytest.approx(0.0, abs=1e-15)
    assert c[0] == pytest.approx(a[0], rel=1e-12)
    # oblique: p transmits more than s (Brewster), the matrix stays physical (|b| <= a, c <= a)
    a, b, c = eq1.wall_mueller(np.cos(np.radians([5.0, 10.0, 20.0])), N_W, N_G, N_A)
    assert np.all(b > 0) and np.all(np.diff(b / a) > 0) and np.all(b ** 2 + c ** 2 <= a ** 2 * (1 + 1e-12))
    # energy: T + R = 1 at a single interface, with R from the Fresnel amplitude formulas
    ci = np.cos(np.radians(30.0))
    ts, tp, ct = eq1.fresnel_t(ci, 1.0, 1.5)
    rs = ((ci - 1.5 * ct) / (ci + 1.5 * ct)) ** 2
    assert ts == pytest.approx(1 - rs) and np.sin(np.arccos(ct)) == pytest.approx(np.sin(np.radians(30.0)) / 1.5)


def test_kernel_matches_direct_spectral_sum():
    """The tabulated G(mu, x) equals the spectral sum done directly at off-grid points."""
    wl = np.arange(400.0, 701.0, 10.0)
    mu = np.linspace(-1, 1, 257)
    s = np.stack([np.stack([(1 + 0.3 * np.sin(w / 50) * m) / (4 * np.pi), -0.1 * (1 - m * m) * w / 550, 0 * m, 0 * m], -1)
                  for w in wl for m in [mu]])
    table = PhaseTable(wl, mu, s)
    sig_s = 2.0 + np.cos(wl / 40.0)
    med = SimpleNamespace(phase_table=table, wavelength_nm=tuple(wl), sigma_s_per_m=tuple(sig_s),
                          sigma_t_per_m=sig_s + 0.3)
    rwl, rr = np.array([420.0, 550.0, 680.0]), np.array([0.2, 1.0, 0.4])
    k = eq1.SpectralKernel.build(med, rwl, rr, x_max_m=1.0)
    grid, w = eq1.response_weights(wl, rwl, rr)
    m_q, x_q = np.array([-0.73, 0.11, 0.9]), np.array([0.05, 0.4, 0.77])
    g11, g12 = k(m_q, x_q)
    for j in range(3):
        ss = np.array([np.interp(lam, wl, sig_s) for lam in grid])
        st = ss + 0.3
        rows = np.array([[np.interp(lam, wl, [np.interp(m_q[j], mu, table.s[i, :, e]) for i in range(len(wl))])
                          for e in (0, 1)] for lam in grid])
        ref = (w * ss * np.exp(-st * x_q[j]))[:, None] * rows
        assert g11[j] == pytest.approx(ref[:, 0].sum(), rel=1e-5)
        assert g12[j] == pytest.approx(ref[:, 1].sum(), rel=1e-4)


# ----------------------------------------------------------------------------------------------
# Against Mitsuba (short versions of the report's checks)

@pytest.fixture(scope="module")
def rig(default_scene):
    from simscatter.config import load_scene
    return load_scene(default_scene)


@pytest.mark.slow
def test_max_depth_4_is_the_first_single_scattering_level(variant, rig):
    """Depth 3 renders exactly 0 (camera, two front-wall interfaces); depth 4 is single scattering
    (matched to Eq. 1 below); depth 5 adds double scattering."""
    from simscatter import validate as V
    from simscatter.medium import coefficients
    from simscatter.render.stokes import render_stokes
    spec = V.sized(rig, 8, 7)
    light = V.default_light(spec)
    med = coefficients(spec, 60.0)
    out = {}
    for depth in (3, 4, 5):
        s = V.point_scene(spec, med, light, depth, 256)
        out[depth] = render_stokes(s, 3, 256)[..., 0].sum()
        del s
    assert out[3] == 0.0 and out[4] > 0
    assert out[5] > 1.2 * out[4]     # 60 ml: double scattering adds > 20% (the report: ~70%)


@pytest.mark.slow
@pytest.mark.parametrize("dose", [10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
def test_single_scatter_render_matches_eq1(variant, rig, dose):
    from simscatter import validate as V
    st = V.Settings(width_px=12, height_px=10, spp_single=4096, spp_full=0, n_seeds=2, supersample=4)
    r = V.compare_dose(rig, dose, V.default_light(rig), st)
    assert r.signal_fraction > 0.8
    assert r.mean_rel_err <= 0.03, r
    assert abs(r.bias) < 0.015, r
    assert r.noise_ratio < 1.5, r          # the residual is Monte Carlo noise, not a model error
    assert r.dop_eq1 > 0.2 and r.dop_diff <= 0.02, r
    m, mask = r.maps, r.maps["mask"]
    for k in (1, 2):                       # the polarization's orientation too, not only its degree
        e = m["eq1"][..., k][mask].sum() / m["eq1"][..., 0][mask].sum()
        s = m["single"][..., k][mask].sum() / m["single"][..., 0][mask].sum()
        assert s == pytest.approx(e, abs=0.02)


@pytest.mark.slow
def test_multiple_scattering_excess_grows_with_dose(variant, rig):
    from simscatter import validate as V
    st = V.Settings(width_px=6, height_px=5, spp_single=256, spp_full=256, n_seeds=2, supersample=2)
    light = V.default_light(rig)
    ex = [V.compare_dose(rig, d, light, st).ms_excess for d in (10.0, 60.0)]
    assert 1.0 < ex[0] < ex[1]


@pytest.mark.slow
def test_eq1_is_fast_and_converged(variant, rig):
    """A 306 x 256 frame (1/16 of the full one) in well under a second per million node-pixels;
    doubling the nodes changes nothing visible (the frame corner nearest the light is the worst)."""
    import time

    from simscatter import validate as V
    from simscatter.medium import coefficients
    spec = V.sized(rig, 306, 256)
    med = coefficients(spec, 60.0)
    light = V.default_light(spec)
    los = V.line_of_sight(spec, med, 1)
    t0 = time.perf_counter()
    S = V.eq1_frame(spec, med, light, 1, 16, los=los)
    dt = time.perf_counter() - t0
    S32 = V.eq1_frame(spec, med, light, 1, 32, los=los)
    assert np.all(np.isfinite(S)) and S[..., 0].min() > 0
    assert np.max(np.abs(S32[..., 0] - S[..., 0])) < 1e-3 * S[..., 0].max()
    assert dt < 10.0


# ----------------------------------------------------------------------------------------------
# Eq. 1 with the rig's lights (eq1.evaluate_rig)

def _rig_lights(env=0.3, panel=0.0, backdrop=None):
    return eq1.RigLights(inner_half_m=(0.2, 0.15, 0.15), wall_thickness_m=0.008, water_ior=N_W, glass_ior=N_G,
                         air_ior=N_A, env_radiance=env, panel_radiance=panel, panel_height_m=0.6, panel_half_m=0.5,
                         backdrop_z_m=-0.208, backdrop_half_m=0.73,
                         backdrop_radiance=np.full((4, 4), env if backdrop is None else backdrop))


def test_rig_uniform_outside_light_closed_form():
    """Uniform unpolarized radiance L0 all around a lossless tank: inside, every direction that can
    reach the air carries n^2 L0 unpolarized (T + R = 1 for s and p separately, summed over the
    reflection branches), the directions trapped by TIR on all six faces carry nothing. So with an
    isotropic phase function and no attenuation S0 = sigma_s L L0 f (1 - R1)(1 - R2) at the front
    wall (normal incidence), f = the coupled fraction of the sphere (dense Monte Carlo here), and no
    polarization. Fails if TIR legs, reflection branches or the (p, s) bookkeeping are wrong."""
    sig, L, L0 = 1e-6, 0.3, 0.3
    k = eq1.SpectralKernel.build(_medium(ISO, sig), *RESPONSE, x_max_m=4.0, n_x=257, full=True)
    S = eq1.evaluate_rig(_los([0.03, -0.02, 0.15], [0, 0, -1], L), _rig_lights(L0), k, nodes=4, n_dirs=2048)[0, 0]
    d = np.random.default_rng(0).normal(size=(400000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    f = np.mean(np.max(np.abs(d), axis=1) > np.sqrt(1 - (N_A / N_W) ** 2))
    r1 = ((N_W - N_G) / (N_W + N_G)) ** 2
    r2 = ((N_G - N_A) / (N_G + N_A)) ** 2
    ref = sig * L * L0 * f * (1 - r1) * (1 - r2)
    assert 0.9 < f < 0.99
    assert S[0] == pytest.approx(ref, rel=0.012)
    assert np.hypot(S[1], S[2]) < 0.01 * S[0]
    # without the reflection branches (cut = 1: transmission at the first face only) it is visibly low
    S1 = eq1.evaluate_rig(_los([0.03, -0.02, 0.15], [0, 0, -1], L), _rig_lights(L0), k, nodes=4, n_dirs=2048,
                          cut=1.0)[0, 0]
    assert S1[0] < 0.9 * ref


def test_null_bsdf_panel_adds_to_what_is_behind(variant):
    """A null-BSDF area emitter adds its radiance to the environment behind it (Eq. 1 assumes it)."""
    import mitsuba as mi
    from simscatter.render.stokes import render_stokes
    T = mi.ScalarTransform4f
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "stokes", "integrator": {"type": "path"}},
        "sensor": {"type": "perspective", "fov": 20, "to_world": T().look_at(origin=[0, 0, 0], target=[0, 1, 0], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 4, "height": 4, "rfilter": {"type": "box"}},
                   "sampler": {"type": "independent", "sample_count": 16}},
        "environment": {"type": "constant", "radiance": {"type": "spectrum", "value": 0.3}},
        "ceiling": {"type": "rectangle", "to_world": T().translate([0, 0.6, 0]).rotate([1, 0, 0], 90).scale(0.5),
                    "emitter": {"type": "area", "radiance": {"type": "spectrum", "value": 5.0}}, "bsdf": {"type": "null"}}})
    S = render_stokes(scene, 0, 64)
    assert S[..., 0].mean() == pytest.approx(5.3, rel=0.01), S[..., 0]   # 5.0 if it hid the environment


@pytest.mark.slow
def test_rig_eq1_matches_the_single_scatter_render(variant, default_scene):
    """Eq. 1 with the rig's lights against simscatter_single (exactly one scattering event, Mitsuba's
    walls, phase function and medium) on a tiny frame at 30 ml: frame S0 within 3%, DoP within 0.02.
    Leaving out the ceiling panel or the backdrop in Eq. 1 breaks the 3%."""
    import dataclasses
    from simscatter import validate as V
    from simscatter.config import load_scene
    from simscatter.medium import coefficients
    spec = V.sized(load_scene(default_scene), 10, 8)
    med = coefficients(spec, 30.0)
    table = np.full((6, 6), 0.05)           # the same table for both sides: a stand-in for measure_backdrop
    lights = V.rig_lights(spec, table)
    los, kern = V.line_of_sight(spec, med, 1), V.rig_kernel(spec, med)
    frame = lambda lt: V.eq1_rig_frame(spec, med, lt, 1, 4, 256, 0, los, kern)
    E = frame(lights)
    R, _ = V.render_mean_se(V.rig_scene(spec, med, table, 1024), [7], 1024)
    assert np.all(np.isfinite(R)) and np.all(np.isfinite(E))
    mask = np.ones(E.shape[:2], bool)
    ratio = R[..., 0].sum() / E[..., 0].sum()
    assert abs(ratio - 1.0) < 0.03, ratio
    assert abs(V.frame_dop(R, mask) - V.frame_dop(E, mask)) < 0.02, (V.frame_dop(R, mask), V.frame_dop(E, mask))
    assert V.frame_dop(E, mask) > 0.1
    assert R[..., 1].sum() > 0 and E[..., 1].sum() > 0                # horizontal: light from above
    assert abs(R[..., 1].sum() / E[..., 1].sum() - 1.0) < 0.06
    for cut in (dataclasses.replace(lights, panel_radiance=0.0),
                dataclasses.replace(lights, backdrop_radiance=np.zeros_like(table))):
        r = R[..., 0].sum() / frame(cut)[..., 0].sum()
        assert abs(r - 1.0) > 0.06, r


@pytest.mark.slow
def test_single_scatter_integrator_point_mode_equals_volpath_depth_4(variant, default_scene):
    """simscatter_single with next-event estimation to a point light in the water against volpath
    max_depth 4 (the existing single-scatter reference): same frame sum within 3 combined SE and DoP."""
    from simscatter import validate as V
    from simscatter.config import load_scene
    from simscatter.medium import coefficients
    spec = V.sized(load_scene(default_scene), 10, 8)
    med = coefficients(spec, 40.0)
    light = V.default_light(spec)
    from simscatter.simulate import rig
    R, se = V.render_mean_se(V.point_scene(spec, med, light, 4, 512), [3, 1003], 512)
    S, se2 = V.render_mean_se(rig.point_light_scene(spec, med, light, 4, 512, integrator="single"), [5, 1005], 512)
    a, b = R[..., 0].sum(), S[..., 0].sum()
    sd = np.sqrt((se[..., 0] ** 2).sum() + (se2[..., 0] ** 2).sum())
    assert abs(a - b) < 3 * sd + 1e-3 * a, (a, b, sd)
    assert sd < 0.02 * a                      # ...and that is a tight test
    m = np.ones(R.shape[:2], bool)
    assert abs(V.frame_dop(R, m) - V.frame_dop(S, m)) < 0.01
