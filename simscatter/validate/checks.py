"""Physics validation checks: renders against closed forms, as numbers (the report: :mod:`.report`).

1. Eq. 1 (the paper's single-scattering backscatter integral, :mod:`simscatter.eq1`) against Mitsuba
   renders of the object-free tank lit by an isotropic point light in the water (environment and
   ceiling off), per dose: single scattering only (``max_depth`` = :data:`SINGLE_SCATTER_MAX_DEPTH`)
   and full multiple scattering (unlimited depth). Metrics: per-pixel relative error of S0, the
   frame DoP of the backscatter, the multiple-scattering excess full / single.
2. Beer-Lambert: a bright panel behind the back wall seen through water whose albedo is 0, so only
   unscattered light arrives: render(tau) / render(clear water) against the response-weighted
   exp(-sigma_t(lambda) d) per pixel, d = the pixel's water path.
3. Malus' law with a finite extinction ratio for :func:`simscatter.camera.micropolarizer_images`.
4. Schechner & Karpel's B_inf, p_scat and t estimated from a capture with the rig's own lights
   (:func:`schechner_karpel_check`) against the simulator's true values (``simulate/truth.py``).
5. Eq. 1 for the rig's own lights (environment, ceiling panel, backdrop; :func:`simscatter.eq1.evaluate_rig`)
   against ``simscatter_single`` renders (:mod:`simscatter.render.single`: exactly one scattering
   event, whatever the number of wall interactions), per dose (:func:`compare_rig_dose`).

Why max_depth 4 is single scattering: volpath counts every interaction, the two delta interfaces of
the front wall included, and a point light is reached only by next-event estimation from a medium
vertex (smooth glass blocks it from anywhere else, and the light is in the water). Depth 3 renders
exactly 0; depth 4 adds the paths camera -> wall -> wall -> one scattering -> light, which is Eq. 1's
line of sight; depth 5 adds double scattering and single scattering after a reflection at the back
wall (tests/test_eq1.py holds all three).

For the rig's own lights max_depth cannot isolate single scattering (the light comes through the
walls after any number of reflections), hence the dedicated integrator of section 5, checked first
against the max_depth-4 render with a point light (tests/test_eq1.py).
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from .. import eq1, polar
from ..config import SpecError
from ..camera import camera_geometry, scene_response
from ..geometry import AIR_IOR, backdrop_geometry
from ..medium import coefficients
from ..simulate import render_stokes, rig
from ..simulate.rig import line_of_sight, render_mean_se, seeds, sized

SINGLE_SCATTER_MAX_DEPTH = 4
#: default point light, as fractions of the tank's inner half extents (x, y, z): above, right and
#: in front of the tank centre, outside the field of view (>= 3 cm from every line of sight)
LIGHT_FRACTION = (0.6, 0.8667, 0.5333)
#: pixels with "enough signal": Eq. 1's S0 above this fraction of the frame median, and the single
#: scatter render's relative Monte Carlo standard error below MAX_REL_SE
SIGNAL_FRACTION = 0.25
MAX_REL_SE = 0.05
PANEL_RADIANCE = 10.0
#: the rig-lights comparison: the backdrop table's size and samples, the longest in-water light path
#: the kernel tabulates (branches beyond are clamped: exp(-sigma_t 4 m) < 1% at 10 ml) and its nodes
BACKDROP_PX = 48
BACKDROP_SPP = 512
RIG_X_MAX_M = 4.0
RIG_X_NODES = 1025


@dataclass(frozen=True)
class Settings:
    width_px: int = 48
    height_px: int = 40
    spp_single: int = 4096        # per seed
    spp_full: int = 1024          # per seed; 0 = no full render
    n_seeds: int = 4
    seed: int = 1
    supersample: int = 4          # Eq. 1 pixel-centre rays per pixel side (the render's box filter)
    nodes: int = eq1.DEFAULT_NODES
    doses_ml: tuple = ()          # () = the scene's doses > 0
    bl_taus: tuple = (0.1, 0.5, 1.0, 2.0, 3.0, 5.0)
    bl_spectral_taus: tuple = (0.1, 1.0, 3.0)
    bl_width_px: int = 32
    bl_height_px: int = 27
    bl_spp: int = 4096
    bl_seeds: int = 4
    light_fraction: tuple = LIGHT_FRACTION
    frame_timing: bool = True     # time Eq. 1 on a full 1224 x 1024 frame
    sk_width_px: int = 96         # Schechner-Karpel check: a capture with the rig's own lights
    sk_height_px: int = 80
    sk_spp: int = 256
    rig_width_px: int = 48        # Eq. 1 with the rig's lights against simscatter_single
    rig_height_px: int = 40
    rig_spp: int = 4096           # per seed (n_seeds seeds): 2048 gave 2.3% noise alone at 10 ml, 3.3% error
    rig_supersample: int = 1
    rig_nodes: int = 6
    rig_dirs: int = 512
    rig_backdrop_px: int = BACKDROP_PX
    rig_backdrop_spp: int = BACKDROP_SPP

    @property
    def seeds(self) -> list[int]:
        """The render seeds of the Eq. 1 and rig-light comparisons (``n_seeds`` of them)."""
        return seeds(self.seed, self.n_seeds)


def default_light(spec, fraction=LIGHT_FRACTION) -> eq1.PointLight:
    half = 0.5 * np.array([spec.tank.inner_width_m, spec.tank.inner_height_m, spec.tank.inner_depth_m])
    f = np.asarray(fraction, float)
    if f.shape != (3,) or np.any(np.abs(f) >= 1.0):
        raise SpecError(f"light position fractions {f.tolist()} must be 3 numbers in (-1, 1): inside the water")
    return eq1.PointLight(tuple((f * half).tolist()), 1.0)


def point_scene(spec, medium, light: eq1.PointLight, max_depth: int, spp: int):
    """The object-free tank lit only by ``light``, rendered by volpath to ``max_depth``
    (:func:`simscatter.simulate.rig.point_light_scene`)."""
    return rig.point_light_scene(spec, medium, light, max_depth, spp)


def eq1_frame(spec, medium, light, supersample: int = 4, nodes: int = eq1.DEFAULT_NODES,
              los: eq1.LineOfSight | None = None) -> np.ndarray:
    """Eq. 1 for ``spec``'s camera: (H, W, 4), each pixel the mean of supersample^2 ray evaluations."""
    los = los or line_of_sight(spec, medium, supersample)
    rwl, rr = scene_response(spec)
    x_max = 2.0 * float(np.linalg.norm([spec.tank.inner_width_m, spec.tank.inner_height_m, spec.tank.inner_depth_m]))
    kernel = eq1.SpectralKernel.build(medium, rwl, rr, x_max_m=x_max)
    cam = camera_geometry(spec)
    S = eq1.evaluate_point(los, light, kernel, water_ior=spec.tank.water_ior, glass_ior=spec.tank.glass_ior,
                           air_ior=AIR_IOR, camera_up=cam.up, nodes=nodes)
    H, W = spec.height_px, spec.width_px
    k = los.shape[0] // H
    return S.reshape(H, k, W, k, 4).mean(axis=(1, 3))


def frame_dop(S, mask) -> float:
    v = S[mask].sum(axis=0)
    return float(np.hypot(v[1], v[2]) / v[0]) if v[0] > 0 else 0.0


def agreement(E, R, se) -> dict:
    """Eq. 1's S0 (``E``) against a render's (``R``, standard error ``se``), all (H, W, 4): the pixels
    with enough signal (``mask``: Eq. 1 above SIGNAL_FRACTION x its median, the render's relative
    standard error below MAX_REL_SE), the per-pixel relative error ``rel`` and its statistics there,
    the mean |error| the noise alone would give, the frame-level bias and the frame DoP difference."""
    e0, r0 = E[..., 0], R[..., 0]
    rel_se = np.divide(se[..., 0], r0, out=np.full_like(r0, np.inf), where=r0 > 0)
    mask = (e0 > SIGNAL_FRACTION * np.median(e0)) & (rel_se < MAX_REL_SE) & (e0 > 0)
    rel = np.divide(r0 - e0, e0, out=np.zeros_like(e0), where=e0 > 0)
    a = np.abs(rel[mask])
    nan = float("nan")
    return {"mask": mask, "rel": rel, "n_pixels": int(mask.sum()),
            "mean_rel_err": float(a.mean()) if a.size else nan,
            "p95_rel_err": float(np.percentile(a, 95)) if a.size else nan,
            "noise_mean_rel_err": float(np.sqrt(2 / np.pi) * np.sqrt(np.mean(rel_se[mask] ** 2))) if a.size else nan,
            "bias": float(r0[mask].sum() / e0[mask].sum() - 1.0) if a.size else nan,
            "noise_ratio": float(np.sqrt(np.mean(rel[mask] ** 2) / np.mean(rel_se[mask] ** 2))) if a.size else nan,
            "dop_diff": abs(frame_dop(R, mask) - frame_dop(E, mask))}


@dataclass
class DoseResult:
    dose_ml: float
    sigma_s_550_per_m: float
    sigma_t_550_per_m: float
    n_pixels: int
    signal_fraction: float
    mean_rel_err: float
    p95_rel_err: float
    noise_mean_rel_err: float     # what noise alone would give: sqrt(2/pi) x rms relative SE
    bias: float                   # sum single / sum Eq. 1 - 1 over the pixels
    noise_ratio: float            # rms relative error / rms relative SE: ~1 when they agree within noise
    dop_eq1: float
    dop_single: float
    dop_full: float
    dop_diff: float               # |DoP single - DoP Eq. 1|, frame (summed Stokes vector)
    pixel_dop_mean_abs_diff: float
    ms_excess: float              # sum S0 full / sum S0 single
    ms_excess_p05: float
    ms_excess_p95: float
    render_single_s: float
    render_full_s: float
    eq1_s: float
    maps: dict = field(default_factory=dict, repr=False)


def compare_dose(spec, dose_ml: float, light, st: Settings) -> DoseResult:
    spec = sized(spec, st.width_px, st.height_px)
    med = coefficients(spec, dose_ml)
    t0 = time.perf_counter()
    E = eq1_frame(spec, med, light, st.supersample, st.nodes)
    t_eq1 = time.perf_counter() - t0
    scene = point_scene(spec, med, light, SINGLE_SCATTER_MAX_DEPTH, st.spp_single)
    t0 = time.perf_counter()
    R, se = render_mean_se(scene, st.seeds, st.spp_single)
    t_single = time.perf_counter() - t0
    del scene
    t0 = time.perf_counter()
    if st.spp_full > 0:
        scene = point_scene(spec, med, light, -1, st.spp_full)
        F, _ = render_mean_se(scene, st.seeds, st.spp_full)
        del scene
    else:                                  # spp_full = 0: no full render (tests of Eq. 1 alone)
        F = np.zeros_like(R)
    t_full = time.perf_counter() - t0
    ag = agreement(E, R, se)
    mask, rel, r0 = ag.pop("mask"), ag.pop("rel"), R[..., 0]
    excess = np.divide(F[..., 0], r0, out=np.zeros_like(r0), where=r0 > 0)
    dop_e, dop_r = polar.dolp(E), polar.dolp(R)
    return DoseResult(
        dose_ml=float(dose_ml), sigma_s_550_per_m=med.at("sigma_s_per_m", 550.0),
        sigma_t_550_per_m=med.at("sigma_t_per_m", 550.0),
        **ag, signal_fraction=float(mask.mean()),
        dop_eq1=frame_dop(E, mask), dop_single=frame_dop(R, mask), dop_full=frame_dop(F, mask),
        pixel_dop_mean_abs_diff=float(np.mean(np.abs(dop_r - dop_e)[mask])),
        ms_excess=float(F[..., 0][mask].sum() / r0[mask].sum()),
        ms_excess_p05=float(np.percentile(excess[mask], 5)), ms_excess_p95=float(np.percentile(excess[mask], 95)),
        render_single_s=t_single, render_full_s=t_full, eq1_s=t_eq1,
        maps={"eq1": E, "single": R, "full": F, "se": se, "mask": mask, "rel": rel,
              "dop_eq1": dop_e, "dop_single": dop_r, "dop_full": polar.dolp(F), "excess": excess})


# ----------------------------------------------------------------------------------------------
# Eq. 1 with the rig's own lights (environment, ceiling panel, backdrop outside the tank)

def measure_backdrop(spec, medium, n_px: int = BACKDROP_PX, spp: int = BACKDROP_SPP, seed: int = 1) -> np.ndarray:
    """The backdrop's outgoing radiance (S0) towards +z, rendered with an orthographic camera between
    the tank and the backdrop: (n_px, n_px) on the pixel centres over the backdrop, row 0 at +y.

    The rig's lights, volpath with unlimited depth, and water that only absorbs (albedo 0, the dose's
    sigma_t): so the light reaching the backdrop through the tank has not scattered, as single
    scattering requires of every light path it counts. Approximations (shared by Eq. 1 and the
    reference render): the backdrop's radiance is taken as unpolarized and the same in every
    direction (its pplastic lobe is broad, alpha 0.6), as measured along the normal."""
    img = render_stokes(rig.backdrop_scene(spec, medium, n_px, spp), seed, spp)
    return np.maximum(img[..., 0], 0.0)


def rig_lights(spec, backdrop_radiance) -> "eq1.RigLights":
    z_b, half = backdrop_geometry(spec)
    lit, tank = spec.lighting, spec.tank
    return eq1.RigLights(
        inner_half_m=(0.5 * tank.inner_width_m, 0.5 * tank.inner_height_m, 0.5 * tank.inner_depth_m),
        wall_thickness_m=tank.wall_thickness_m, water_ior=tank.water_ior, glass_ior=tank.glass_ior,
        air_ior=AIR_IOR, env_radiance=lit.radiance, panel_radiance=lit.ceiling_radiance,
        panel_height_m=lit.ceiling_height_m, panel_half_m=0.5 * lit.ceiling_size_m,
        backdrop_z_m=z_b, backdrop_half_m=half, backdrop_radiance=np.asarray(backdrop_radiance, float))


def rig_scene(spec, medium, backdrop_radiance, spp: int):
    """The object-free tank with the rig's own lights, rendered by ``simscatter_single`` (exactly one
    scattering event; the backdrop's radiance from the table)."""
    return rig.single_scatter_scene(spec, medium, backdrop_radiance, spp)


def rig_kernel(spec, medium, x_max_m: float = RIG_X_MAX_M):
    rwl, rr = scene_response(spec)
    return eq1.SpectralKernel.build(medium, rwl, rr, x_max_m=x_max_m, n_x=RIG_X_NODES, full=True)


def eq1_rig_frame(spec, medium, lights, supersample: int = 1, nodes: int = 8, n_dirs: int = eq1.WATER_DIR_NODES,
                  seed: int = 0, los=None, kernel=None) -> np.ndarray:
    """Eq. 1 with the rig's lights for ``spec``'s camera: (H, W, 4), supersample^2 rays per pixel."""
    los = los or line_of_sight(spec, medium, supersample)
    kernel = kernel or rig_kernel(spec, medium)
    S = eq1.evaluate_rig(los, lights, kernel, camera_up=camera_geometry(spec).up, nodes=nodes, n_dirs=n_dirs,
                         seed=seed)
    H, W = spec.height_px, spec.width_px
    k = los.shape[0] // H
    return S.reshape(H, k, W, k, 4).mean(axis=(1, 3))


@dataclass
class RigDoseResult:
    dose_ml: float
    sigma_t_550_per_m: float
    n_pixels: int
    mean_rel_err: float
    p95_rel_err: float
    noise_mean_rel_err: float
    bias: float                   # sum render / sum Eq. 1 - 1 over the pixels
    dop_eq1: float
    dop_render: float
    dop_diff: float
    backdrop_share: float         # Eq. 1's S0 from light off the backdrop / total (frame)
    panel_share: float            # ... from the ceiling panel
    eq1_s: float
    render_s: float
    maps: dict = field(default_factory=dict, repr=False)


def compare_rig_dose(spec, dose_ml: float, st: Settings, shares: bool = True) -> RigDoseResult:
    """Eq. 1 with the rig's lights against the ``simscatter_single`` render, one dose."""
    spec = sized(spec, st.rig_width_px, st.rig_height_px)
    med = coefficients(spec, dose_ml)
    table = measure_backdrop(spec, med, st.rig_backdrop_px, st.rig_backdrop_spp, st.seed)
    lights = rig_lights(spec, table)
    los = line_of_sight(spec, med, st.rig_supersample)
    kernel = rig_kernel(spec, med)
    t0 = time.perf_counter()
    E = eq1_rig_frame(spec, med, lights, st.rig_supersample, st.rig_nodes, st.rig_dirs, st.seed, los, kernel)
    t_eq1 = time.perf_counter() - t0
    share_b = share_p = float("nan")
    if shares:   # frame sums only: half the quadrature is plenty
        q = (st.rig_supersample, max(2, st.rig_nodes // 2), max(64, st.rig_dirs // 2), st.seed, los, kernel)
        base = eq1_rig_frame(spec, med, lights, *q)[..., 0].sum()
        no_b = eq1_rig_frame(spec, med, dataclasses.replace(lights, backdrop_radiance=np.zeros_like(table)), *q)
        no_p = eq1_rig_frame(spec, med, dataclasses.replace(lights, panel_radiance=0.0), *q)
        share_b = float(1.0 - no_b[..., 0].sum() / base)
        share_p = float(1.0 - no_p[..., 0].sum() / base)
    scene = rig_scene(spec, med, table, st.rig_spp)
    t0 = time.perf_counter()
    R, se = render_mean_se(scene, st.seeds, st.rig_spp)
    t_r = time.perf_counter() - t0
    del scene
    ag = agreement(E, R, se)
    mask, rel = ag.pop("mask"), ag.pop("rel")
    del ag["noise_ratio"]
    return RigDoseResult(
        dose_ml=float(dose_ml), sigma_t_550_per_m=med.at("sigma_t_per_m", 550.0),
        **ag, dop_eq1=frame_dop(E, mask), dop_render=frame_dop(R, mask),
        backdrop_share=share_b, panel_share=share_p, eq1_s=t_eq1, render_s=t_r,
        maps={"eq1": E, "render": R, "se": se, "mask": mask, "rel": rel, "backdrop": table})


# ----------------------------------------------------------------------------------------------
# Beer-Lambert

@dataclass
class BeerLambertRow:
    tau_550: float
    spectral: bool
    rendered: float      # sum render(tau) / sum render(clear) over the panel's pixels
    expected: float      # the same ratio of sum render(clear) x response-weighted exp(-sigma_t d)
    rel_err: float
    rel_se: float
    render_s: float


def panel_scene(spec, medium, sigma_t_per_m, spp):
    """Object-free tank, water that only absorbs (albedo 0) with the given spectral sigma_t on the
    medium's grid, and a flat panel of :data:`PANEL_RADIANCE` just behind the back wall covering the view."""
    return rig.panel_scene(spec, medium, sigma_t_per_m, spp, PANEL_RADIANCE)


def beer_lambert(spec, st: Settings, taus=None, spectral=False, dose_ml=None) -> list[BeerLambertRow]:
    """render(tau)/render(clear) against exp(-sigma_t d). ``spectral``: the emulsion's sigma_t(lambda)
    at the highest dose scaled to tau at 550 nm across the tank; otherwise a flat sigma_t = c."""
    spec = sized(spec, st.bl_width_px, st.bl_height_px, **{"render.max_depth": -1})
    dose = dose_ml if dose_ml is not None else max(spec.medium.dose_levels_ml)
    med = coefficients(spec, dose)
    wl = np.asarray(med.wavelength_nm, float)
    shape = np.asarray(med.sigma_t_per_m, float) if spectral else np.ones_like(wl)
    shape = shape / np.interp(550.0, wl, shape)
    rwl, rr = scene_response(spec)
    grid, w = eq1.response_weights(wl, rwl, rr)
    shape_f = np.interp(grid, wl, shape)
    d_m = line_of_sight(spec, med, 1).path_m.reshape(spec.height_px, spec.width_px)
    bl_seeds = seeds(st.seed, st.bl_seeds)
    clear = panel_scene(spec, med, np.zeros_like(wl), st.bl_spp)
    R0, _ = render_mean_se(clear, bl_seeds[:1], st.bl_spp)
    del clear
    r0 = R0[..., 0]
    lit = r0 > 0.5 * r0.max()
    rows = []
    for tau in (taus if taus is not None else (st.bl_spectral_taus if spectral else st.bl_taus)):
        c = float(tau) / spec.tank.inner_depth_m       # sigma_t at 550 nm [1/m]
        scene = panel_scene(spec, med, c * shape, st.bl_spp)
        t0 = time.perf_counter()
        sums = np.array([render_stokes(scene, s, st.bl_spp)[..., 0][lit].sum() for s in bl_seeds])
        dt = time.perf_counter() - t0
        del scene
        trans = (np.exp(-np.outer(d_m[lit], c * shape_f)) @ w)
        expected = float((r0[lit] * trans).sum() / r0[lit].sum())
        rendered = float(sums.mean() / r0[lit].sum())
        se = float(sums.std(ddof=1) / np.sqrt(len(sums)) / r0[lit].sum()) if len(sums) > 1 else 0.0
        rows.append(BeerLambertRow(float(tau), bool(spectral), rendered, expected, rendered / expected - 1.0,
                                   se / expected, dt))
    return rows


# ----------------------------------------------------------------------------------------------
# Malus' law

def malus_check(extinction_ratios=(np.inf, 300.0, 30.0, 3.0, 1.0), n: int = 200, seed: int = 0) -> list[dict]:
    """micropolarizer_images against I_t = S0 [(k1 + k2)/2 + (k1 - k2)/2 p cos 2(t - psi)], k1 = 1,
    k2 = 1/ER (Malus' law for a partial polarizer, Born & Wolf sect. 1.4; Collett 2005 ch. 4),
    for random partially polarized Stokes vectors (degree p, angle psi)."""
    from ..camera import ANGLES_DEG, micropolarizer_images
    rng = np.random.default_rng(seed)
    s0 = rng.uniform(0.1, 2.0, n)
    p = rng.uniform(0.0, 1.0, n)
    psi = rng.uniform(-np.pi / 2, np.pi / 2, n)
    stokes = np.stack([s0, s0 * p * np.cos(2 * psi), s0 * p * np.sin(2 * psi), np.zeros(n)], axis=-1)
    t = np.radians(np.asarray(ANGLES_DEG, float))
    rows = []
    for er in extinction_ratios:
        k1, k2 = 1.0, (0.0 if np.isinf(er) else 1.0 / er)
        ref = s0[:, None] * (0.5 * (k1 + k2) + 0.5 * (k1 - k2) * p[:, None] * np.cos(2 * (t[None, :] - psi[:, None])))
        got = micropolarizer_images(stokes, er)
        rows.append({"extinction_ratio": float(er), "max_abs_err": float(np.max(np.abs(got - ref))),
                     "max_rel_err": float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-12)))})
    return rows


# ----------------------------------------------------------------------------------------------
# Timing and the report

def time_full_frame(spec, dose_ml, light, nodes=eq1.DEFAULT_NODES) -> dict:
    """Eq. 1 on the rig's full 1224 x 1024 frame (one ray per pixel): trace and evaluation times."""
    med = coefficients(spec, dose_ml)
    full = sized(spec, spec.camera.sensor_width_px // 2, spec.camera.sensor_height_px // 2)
    t0 = time.perf_counter()
    los = line_of_sight(full, med, 1)
    t1 = time.perf_counter()
    S = eq1_frame(full, med, light, 1, nodes, los=los)
    t2 = time.perf_counter()
    S_half = eq1_frame(full, med, light, 1, nodes // 2, los=los)
    conv = float(np.max(np.abs(S_half[..., 0] - S[..., 0])) / S[..., 0].max())
    return {"width_px": full.width_px, "height_px": full.height_px, "nodes": nodes, "trace_s": t1 - t0,
            "eval_s": t2 - t1, "max_rel_change_half_nodes": conv}


def schechner_karpel_check(spec, dose_ml: float, st: Settings, shape: str = "sphere") -> dict:
    """Schechner & Karpel's B_inf, p_scat and t estimated from a capture of ``shape`` in the rig (its own
    lights, sensor noise off, so the model's error is not hidden in noise) against their true values:

    - t: the true direct transmission along each object pixel's water path (truth.py's ``t``), and
      ``t_object``, the object light's transmission with forward scattering;
    - B: the backscatter in front of the object, rendered with the object a perfect absorber;
    - B_inf: what object-free pixels would show with an infinitely deep tank. In the model
      I = J t + B_inf (1 - t) an object-free pixel, which sees the black backdrop through the whole
      tank, shows B_inf (1 - t_bg); so B_inf = B / (1 - t_bg) there, t_bg = the direct
      transmission of its full water path. SK takes those pixels as B_inf itself (t_bg = 0).
    """
    from scipy import ndimage

    from ..capture import capture
    from ..descatter.methods import schechner_karpel, schechner_karpel_estimate
    from ..materials import load_material
    from ..simulate.truth import compute_truth, response_weighted_transmission
    sp = sized(spec, st.sk_width_px, st.sk_height_px,
               **{"object.shape": shape, "camera.noise": "off", "render.denoise": "off"})  # never denoised
    mat = load_material(sp.object.material)
    cap, _ = capture(sp, mat, "front", dose_ml, k=1, seed=st.seed, spp=st.sk_spp, with_clean=False)
    gain = cap.metadata["sensor"]["gain_per_radiance"]
    tr = compute_truth(sp, mat, "front", dose_ml, seed=st.seed, spp=int(cap.metadata["spp"]), gain=gain)
    gt = cap.ground_truth
    mask = gt.mask
    background = ~ndimage.binary_dilation(mask, iterations=max(2, st.sk_width_px // 24))  # away from the object's halo
    est = schechner_karpel_estimate(cap.images, background)
    _, t_est, b_est = schechner_karpel(cap.images, estimate=est, return_maps=True)
    medium = coefficients(sp, dose_ml)
    rwl, rr = scene_response(sp)
    t_bg = response_weighted_transmission(medium.wavelength_nm, medium.sigma_t_per_m, gt.water_path_m[background], rwl, rr)
    b_true_s = polar.stokes_from_images(tr.B.astype(np.float64))
    b_inf_true = float((b_true_s[background][:, 0] / (1.0 - t_bg)).mean())
    b_mask = b_true_s[mask].mean(axis=0)
    p_true = float(np.hypot(b_mask[1], b_mask[2]) / b_mask[0])
    b_est_s0 = b_est.sum(axis=-1)[mask] / 2.0  # I0 + I45 + I90 + I135 = 2 S0
    return {"dose_ml": float(dose_ml), "pixels_object": int(mask.sum()), "pixels_background": int(background.sum()),
            "b_inf_est": est.b_inf, "b_inf_true": b_inf_true, "b_inf_ratio": est.b_inf / b_inf_true,
            "t_bg_mean": float(t_bg.mean()),
            "p_scat_est": est.p_scat, "p_scat_true": p_true,
            "t_est_mean": float(t_est[mask].mean()), "t_true_mean": float(tr.t[mask].mean()),
            "t_object_mean": float(tr.t_object[mask].mean()),
            "t_mean_abs_err": float(np.abs(t_est[mask] - tr.t[mask]).mean()),
            "b_est_mean": float(b_est_s0.mean()), "b_true_mean": float(b_true_s[mask][:, 0].mean()),
            "b_mean_rel_err": float(np.abs(b_est_s0 - b_true_s[mask][:, 0]).mean() / b_true_s[mask][:, 0].mean())}


#: a smoke run (``simscatter validate --quick``, tests): tiny frames, few samples
QUICK = Settings(width_px=16, height_px=14, spp_single=1024, spp_full=64, n_seeds=2, bl_taus=(1.0,),
                 bl_spectral_taus=(), bl_width_px=8, bl_height_px=7, bl_spp=256, bl_seeds=2, frame_timing=False,
                 sk_width_px=24, sk_height_px=20, sk_spp=16, rig_width_px=10, rig_height_px=8, rig_spp=256,
                 rig_nodes=4, rig_dirs=192, rig_backdrop_px=12, rig_backdrop_spp=64)

DOSE_FIELDS = [f for f in DoseResult.__dataclass_fields__ if f != "maps"]
RIG_FIELDS = [f for f in RigDoseResult.__dataclass_fields__ if f != "maps"]


def run_checks(spec, st: Settings = Settings(), log=print, progress=None) -> dict:
    """Run every check; returns {"light", "doses", "beer_lambert", "malus", "timing", "schechner_karpel",
    "rig_lights"} (numbers and maps; :func:`simscatter.validate.report.write_report` writes them).
    ``progress``: a :class:`simscatter.progress.Progress`, told after each check (stderr only)."""
    light = default_light(spec, st.light_fraction)
    doses = [float(d) for d in (st.doses_ml or spec.medium.dose_levels_ml) if d > 0]
    if progress is not None:
        progress.total = (len(doses) + 2 + bool(st.bl_spectral_taus) + bool(st.frame_timing)
                          + (len(doses) if st.sk_spp else 0) + (len(doses) if st.rig_spp else 0))
    step = progress.step if progress is not None else (lambda text: None)
    results = []
    for dose in doses:
        r = compare_dose(spec, dose, light, st)
        step(f"Eq. 1 at {dose:g} ml")
        log(f"  {dose:g} ml: mean |rel err| {100 * r.mean_rel_err:.2f}%  p95 {100 * r.p95_rel_err:.2f}%  "
            f"DoP {r.dop_single:.3f} vs Eq.1 {r.dop_eq1:.3f}  MS excess {r.ms_excess:.3f}")
        results.append(r)
    bl = beer_lambert(spec, st)
    step("Beer-Lambert")
    if st.bl_spectral_taus:
        bl += beer_lambert(spec, st, spectral=True)
        step("Beer-Lambert, spectral")
    for b in bl:
        log(f"  Beer-Lambert tau {b.tau_550:g} ({'spectral' if b.spectral else 'flat'}): {100 * b.rel_err:+.3f}% "
            f"(SE {100 * b.rel_se:.3f}%)")
    malus = malus_check()
    step("Malus")
    timing = time_full_frame(spec, doses[-1], light, st.nodes) if st.frame_timing else None
    if st.frame_timing:
        step("full-frame timing")
    sk = []
    for dose in (doses if st.sk_spp else []):
        sk.append(schechner_karpel_check(spec, dose, st))
        step(f"Schechner-Karpel at {dose:g} ml")
    for r in sk:
        log(f"  Schechner-Karpel {r['dose_ml']:g} ml: B_inf est/true {r['b_inf_ratio']:.3f}, p_scat "
            f"{r['p_scat_est']:.3f} vs {r['p_scat_true']:.3f}, t {r['t_est_mean']:.3f} vs {r['t_true_mean']:.3f}")
    rig_rows = []
    for dose in (doses if st.rig_spp else []):
        r = compare_rig_dose(spec, dose, st)
        step(f"rig lights at {dose:g} ml")
        log(f"  rig lights {dose:g} ml: mean |rel err| {100 * r.mean_rel_err:.2f}%  p95 {100 * r.p95_rel_err:.2f}%  "
            f"DoP {r.dop_render:.3f} vs Eq.1 {r.dop_eq1:.3f}  Eq. 1 {r.eq1_s:.1f} s")
        rig_rows.append(r)
    return {"light": light, "doses": results, "beer_lambert": bl, "malus": malus, "timing": timing,
            "schechner_karpel": sk, "rig_lights": rig_rows}
