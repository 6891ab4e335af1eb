"""simscatter_tank (render/tank.py): the refracted connection against brute-force ray sampling, its
Fresnel chain against Mitsuba's dielectric BSDF, a white furnace, and unbiasedness against volpath
in the default rig at 0, 10, 30 and 60 ml."""
from __future__ import annotations

import numpy as np
import pytest

from simscatter.render.scene import register_plugins


N_W, N_G, N_A = 1.3347, 1.525, 1.000277
pytestmark = pytest.mark.requires_jit  # simscatter_tank is a JIT kernel; the scalar fallback renders with volpath


def _trace_layers(d, hw, hg, ha):
    """Brute force: straight rays through the layers with Snell's law, each direction d (unit, the
    layer normal is +z) -> in-plane landing offset on the far plane, and whether it gets there."""
    s = N_W * np.hypot(d[:, 0], d[:, 1])
    u = d[:, :2] / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)[:, None]
    ok = s < N_A
    sc = np.minimum(s, N_A * (1 - 1e-12))
    rho = sum(h * sc / np.sqrt(n * n - sc * sc) for h, n in ((hw, N_W), (hg, N_G), (ha, N_A)))
    return u * rho[:, None], ok


@pytest.mark.slow
@pytest.mark.parametrize("rho_m", [0.0, 0.3, 0.9, 1.6])
def test_layer_jacobian_matches_brute_force_ray_sampling(jit, rho_m):
    """d omega / dA on the far plane: rays shot uniformly into a small cone around the solved
    direction, traced through water, glass and air, counted in a small square around the target.
    rho = 1.6 m through 0.44 m of air is 74 deg in air, 46 deg in water: 2.3 deg from the critical angle."""
    from simscatter.render.tank import layer_jacobian, solve_layers
    mi, dr = jit.mi, jit.dr
    hw, hg, ha = 0.1, 0.008, 0.44
    s, conv = solve_layers(dr, mi.Float(hw), mi.Float(hg), mi.Float(ha), mi.Float(rho_m), N_W, N_G, N_A)
    assert bool(conv[0])
    s = float(s[0])
    rho = sum(h * s / np.sqrt(n * n - s * s) for h, n in ((hw, N_W), (hg, N_G), (ha, N_A)))
    assert abs(rho - rho_m) < 1e-5 + 1e-4 * rho_m
    jac = float(layer_jacobian(dr, mi.Float(s), hw, hg, ha, N_W, N_G, N_A)[0][0])
    rng = np.random.default_rng(7)
    sw = s / N_W
    d0 = np.array([sw, 0.0, np.sqrt(1 - sw * sw)])
    e1 = np.array([d0[2], 0.0, -d0[0]])
    e2 = np.cross(d0, e1)
    box = 0.002
    # a cone 5x wider than the box's image (which could only lower the count if it were too narrow)
    n, alpha = 1_500_000, 5.0 * box * np.sqrt(jac)
    cos_a = 1 - rng.random(n) * (1 - np.cos(alpha))
    phi = 2 * np.pi * rng.random(n)
    sin_a = np.sqrt(1 - cos_a ** 2)
    d = cos_a[:, None] * d0 + sin_a[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    xy, ok = _trace_layers(d, hw, hg, ha)
    inside = ok & (np.abs(xy[:, 0] - rho_m) < box / 2) & (np.abs(xy[:, 1]) < box / 2)
    count = int(inside.sum())
    est = 2 * np.pi * (1 - np.cos(alpha)) * count / n / box ** 2
    assert count > 5000
    assert jac == pytest.approx(est, rel=4.0 / np.sqrt(count) + 0.01)
    # the straight-line 1/r^2 (no refraction) is far off: the test can tell
    r2 = rho_m ** 2 + (hw + hg + ha) ** 2
    assert abs(1 / r2 * (hw + hg + ha) / np.sqrt(r2) - est) > 0.1 * est


def test_layer_jacobian_limits(jit):
    """Equal indices: cos / r^2 on a plane parallel to the layers. On the normal: apparent depth."""
    from simscatter.render.tank import layer_jacobian
    mi, dr = jit.mi, jit.dr
    h, n = 0.5, 1.3
    for s in (0.0, 0.4, 0.9):
        jac, cw, ca = layer_jacobian(dr, mi.Float(s), h / 3, h / 3, h / 3, n, n, n)
        cos_t = np.sqrt(1 - (s / n) ** 2)
        assert float(jac[0]) == pytest.approx(cos_t ** 3 / h ** 2, rel=1e-5)
    jac, _, _ = layer_jacobian(dr, mi.Float(0.0), 0.1, 0.008, 0.44, N_W, N_G, N_A)
    assert float(jac[0]) == pytest.approx(1 / (N_W ** 2 * (0.1 / N_W + 0.008 / N_G + 0.44 / N_A) ** 2), rel=1e-5)


def test_russian_roulette_survival(jit):
    """Below the cap depth a path whose throughput has not fallen always survives (no 1/0.95 boost
    at every reflection of light trapped in the box); a fallen throughput is its own survival
    probability; beyond the cap depth survival is at most 0.95, so every path ends."""
    from simscatter.render.tank import RR_CAP_DEPTH, rr_survival
    mi, dr = jit.mi, jit.dr
    thr = mi.Float([0.01, 0.5, 0.97, 1.0, 3.0])
    below = np.array(rr_survival(dr, thr, mi.UInt32(RR_CAP_DEPTH)))
    above = np.array(rr_survival(dr, thr, mi.UInt32(RR_CAP_DEPTH + 1)))
    assert below == pytest.approx([0.01, 0.5, 0.97, 1.0, 1.0])
    assert above == pytest.approx([0.01, 0.5, 0.95, 0.95, 0.95])
    assert RR_CAP_DEPTH >= 64
    with pytest.raises(Exception, match="rr_cap_depth must be >= 0"):
        from simscatter.render import tank
        register_plugins()
        mi.load_dict({"type": tank.PLUGIN, "rr_cap_depth": -1})


def test_solver_converges_over_the_rig(jit):
    """Water 0-0.3 m, glass 8 mm, air 5 mm-0.6 m, offsets 0-1.5 m: converged nearly everywhere,
    and where it says so the offset matches."""
    from simscatter.render.tank import solve_layers
    mi, dr = jit.mi, jit.dr
    rng = np.random.default_rng(1)
    n = 100_000
    hw, ha, rho = rng.uniform(0, 0.3, n), rng.uniform(0.005, 0.6, n), rng.uniform(0, 1.5, n)
    s, conv = solve_layers(dr, mi.Float(hw), mi.Float(np.full(n, 0.008)), mi.Float(ha), mi.Float(rho), N_W, N_G, N_A)
    s, conv = np.array(s, np.float64), np.array(conv)
    assert conv.mean() > 0.999
    sc = np.minimum(s, N_A * (1 - 1e-7))
    got = sum(h * sc / np.sqrt(nn * nn - sc * sc) for h, nn in ((hw, N_W), (0.008, N_G), (ha, N_A)))
    good = conv & (s < N_A * 0.999)
    assert np.all(np.abs(got - rho)[good] < 2e-4 + 2e-3 * rho[good])


@pytest.fixture(scope="module")
def quick_tank(jit):
    from simscatter.config import load_scene as load_spec
    from simscatter.materials import load_material
    from simscatter.render import tank
    from simscatter.simulate import Shot
    from simscatter._paths import data_dir
    mi, dr = jit.mi, jit.dr
    spec = load_spec(data_dir("scenes") / "quick.toml")
    scene = Shot(spec, load_material(spec.object.material), "front", 0.0).scene(albedo=False, spp=4)
    integ = mi.load_dict(tank.integrator_dict(spec))
    return scene, integ, integ._tank(scene), spec


def _dielectric_chain(mi, dr, shape, p, normal, d_in, wl):
    """Reference: the shape's own dielectric BSDF sampled on its transmitted lobe, rotated to world
    bases as a path tracer does (times the lobe's selection probability)."""
    si = dr.zeros(mi.SurfaceInteraction3f)
    si.p, si.n, si.sh_frame = p, normal, mi.Frame3f(normal)
    si.wi = si.sh_frame.to_local(-d_in)
    si.wavelengths = wl
    bs, w = shape.bsdf().sample(mi.BSDFContext(), si, 1.0, mi.Point2f(0.5, 0.5), True)
    return si.to_world_mueller(w * bs.pdf, -bs.wo, si.wi), si.to_world(bs.wo)


def test_fresnel_chain_matches_mitsuba_dielectrics(quick_tank, jit):
    """The closed-form chain (one basis, mueller.specular_transmission) equals the product of the
    water cube's and the glass cube's dielectric BSDFs on the same refracted path, and the
    refracted directions agree: through the top and a side wall, near normal and near grazing."""
    from simscatter.render import tank as tk
    mi, dr = jit.mi, jit.dr
    scene, integ, shapes, spec = quick_tank
    bw, bg = shapes["water"].bbox(), shapes["glass"].bbox()
    hi = [0.5 * (bw.max[a] - bw.min[a]) for a in range(3)]
    ho = [0.5 * (bg.max[a] - bg.min[a]) for a in range(3)]
    wl = mi.UnpolarizedSpectrum(550.0)
    cases = [((0.0, 0.0, 0.05), (0.01, 0.6, 0.0), (0, 1, 0)), ((0.05, -0.1, 0.0), (0.45, 0.6, 0.2), (0, 1, 0)),
             ((0.1, 0.1, 0.05), (0.3, 0.6, 0.1), (1, 0, 0)), ((0.0, 0.05, 0.1), (0.0, 0.6, 0.45), (0, 0, 1))]
    checked = 0
    for P, Y, n in cases:
        P, Y, n = mi.Point3f(*P), mi.Point3f(*Y), mi.Vector3f(*map(float, n))
        geo = integ.conn.wall_geometry(P, Y, n, hi, ho)
        if not bool(geo.ok[0]):
            continue
        checked += 1
        chain = integ.conn.chain(geo, n, wl)
        sin_g = float(geo.s[0]) / N_G
        d_g = mi.Vector3f(sin_g * geo.u + float(np.sqrt(1 - sin_g ** 2)) * n)
        M1, d1 = _dielectric_chain(mi, dr, shapes["water"], geo.q1, n, geo.d_w, wl)
        M2, d2 = _dielectric_chain(mi, dr, shapes["glass"], geo.q2, n, d_g, wl)
        ref = tk._matvec(M1, tk._col0(M2))
        assert float(dr.norm(d1 - d_g)[0]) < 1e-5 and float(dr.norm(d2 - geo.d_a)[0]) < 1e-5
        for k in range(4):
            assert np.allclose(np.array(chain[k])[:, 0], np.array(ref[k])[:, 0], atol=2e-5), k
        assert float(np.array(chain[0])[0, 0]) > 1.0          # (n_w / n_a)^2 radiance gain
    assert checked >= 3


def test_white_furnace(jit):
    """Index-matched walls, a non-absorbing medium with the Mie phase matrix, a uniform
    unpolarized environment of radiance 1, nothing else: S0 = 1 and S1 = S2 = 0 everywhere."""
    from simscatter.config import load_scene as load_spec
    from simscatter.medium import coefficients
    from simscatter.render.scene import AIR_IOR
    from simscatter.render.stokes import render_stokes
    from simscatter.simulate import rig
    spec = load_spec("quick").with_overrides({
        "tank.glass_ior": AIR_IOR, "tank.water_ior": AIR_IOR, "lighting.radiance": 1.0,
        "lighting.ceiling_radiance": 0.0, "render.width_px": 24, "render.height_px": 20})
    scene = rig.furnace_scene(spec, coefficients(spec, 60.0), sigma_t_per_m=8.0, spp=64)
    s = render_stokes(scene, seed=3, spp=64)
    assert s[..., 0].mean() == pytest.approx(1.0, rel=0.01)
    assert abs(s[..., 1].mean()) < 0.01 and abs(s[..., 2].mean()) < 0.01


def _render(spec, integrator, dose, seeds, spp):
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    spec = spec.with_overrides({"render.integrator": integrator})
    shot = Shot(spec, load_material(spec.object.material), "front", dose)
    scene = shot.scene(spp=spp)
    return np.stack([shot.render(scene, seed, spp) for seed in seeds])


@pytest.mark.slow
@pytest.mark.parametrize("dose_ml", [0.0, 10.0, 30.0, 60.0])
def test_unbiased_against_volpath(jit, dose_ml):
    """Default rig (vase, resin, ceiling panel and room light), 32x27 px: S0, S1, S2 means over the
    object, the backdrop and the frame within 3 standard errors of volpath's, and the per-pixel
    z-scores of S0 spread about 1 (the two estimators agree pixel by pixel, not only on average; the
    median of z is not tested: volpath's per-pixel means are right-skewed at these sample counts)."""
    from simscatter.config import load_scene as load_spec
    from simscatter.materials import load_material
    from simscatter.simulate import Shot
    from simscatter._paths import data_dir
    spec = load_spec(data_dir("scenes") / "mus_polar3d.toml").with_overrides({
        "camera.noise": "off", "render.width_px": 32, "render.height_px": 27, "render.sampler": "independent"})
    k = 5
    a = _render(spec, "tank", dose_ml, range(10, 10 + k), 48)
    b = _render(spec, "volpath", dose_ml, range(100, 100 + k), 64)
    shot = Shot(spec, load_material(spec.object.material), "front", 0.0)
    mask = shot.trace(shot.scene(albedo=False, spp=1)).mask
    assert 0.05 < mask.mean() < 0.5
    for region in (mask, ~mask, np.ones_like(mask)):
        for c in range(3):
            ma, mb = a[..., c].mean(0)[region], b[..., c].mean(0)[region]
            va, vb = a[..., c].var(0, ddof=1)[region] / k, b[..., c].var(0, ddof=1)[region] / k
            se = np.sqrt(va.sum() + vb.sum()) / region.sum()
            assert abs(ma.mean() - mb.mean()) < 3 * se + 1e-6, (dose_ml, c, ma.mean(), mb.mean(), se)
    z = (a[..., 0].mean(0) - b[..., 0].mean(0)) / np.sqrt(a[..., 0].var(0, ddof=1) / k + b[..., 0].var(0, ddof=1) / k)
    spread = 1.4826 * np.median(np.abs(z - np.median(z)))   # robust: volpath's fireflies skew the variance
    assert 0.7 < spread < 1.4
