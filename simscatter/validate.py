"""Physics validation suite: renders against closed forms, written as a report (Markdown, PNG, CSV).

1. Eq. 1 (the paper's single-scattering backscatter integral, :mod:`simscatter.eq1`) against Mitsuba
   renders of the object-free tank lit by an isotropic point light in the water (environment and
   ceiling off), per dose: single scattering only (``max_depth`` = :data:`SINGLE_SCATTER_MAX_DEPTH`)
   and full multiple scattering (unlimited depth). Metrics: per-pixel relative error of S0, the
   frame DoP of the backscatter, the multiple-scattering excess full / single.
2. Beer-Lambert: a bright panel behind the back wall seen through water whose albedo is 0, so only
   unscattered light arrives: render(tau) / render(clear water) against the response-weighted
   exp(-sigma_t(lambda) d) per pixel, d = the pixel's water path.
3. Malus' law with a finite extinction ratio for :func:`simscatter.camera.analyzer_images`.
4. Schechner & Karpel's B_inf, p_scat and t estimated from a capture with the rig's own lights
   (:func:`schechner_karpel_check`) against the simulator's true values (``descatter/truth.py``).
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

import csv
import dataclasses
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import eq1
from ._atomic import atomic_path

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
DUMMY_OBJECT = {"type": "sphere", "radius": 1e-4, "center": [0.0, -10.0, 0.0]}  # far below: no effect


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


def _setup():
    from .render import variant
    from .render.scene import register_plugins
    variant.setup()
    register_plugins()


def default_light(spec, fraction=LIGHT_FRACTION) -> eq1.PointLight:
    half = 0.5 * np.array([spec.tank.inner_width_m, spec.tank.inner_height_m, spec.tank.inner_depth_m])
    f = np.asarray(fraction, float)
    if f.shape != (3,) or np.any(np.abs(f) >= 1.0):
        from .config import SpecError
        raise SpecError(f"light position fractions {f.tolist()} must be 3 numbers in (-1, 1): inside the water")
    return eq1.PointLight(tuple((f * half).tolist()), 1.0)


def _sized(spec, w, h, **more):
    return spec.with_overrides({"render.width_px": int(w), "render.height_px": int(h)} | more)


def _base_dict(spec, medium, spp):
    from .materials import load_material
    from .render import scene as sc
    d = sc.scene_dict(spec, load_material(spec.object.material), medium, spp=spp)
    d.pop("environment", None)
    d.pop("ceiling", None)
    d[sc.OBJECT_ID] = dict(DUMMY_OBJECT)  # ground truth traces need a shape called "object"
    return d


def point_scene(spec, medium, light: eq1.PointLight, max_depth: int, spp: int):
    """The object-free tank lit only by ``light`` in the water, rendered by volpath: its
    ``max_depth`` isolates single scattering, and a point light in the water is found only by its
    next-event estimation (simscatter_tank samples the ceiling panel, which this scene does not have)."""
    import mitsuba as mi
    d = _base_dict(spec.with_overrides({"render.max_depth": int(max_depth), "render.integrator": "volpath"}), medium, spp)
    d["light"] = light.mitsuba_dict()
    return mi.load_dict(d)


def line_of_sight(spec, medium, supersample: int = 1) -> eq1.LineOfSight:
    import mitsuba as mi
    from .render import scene as sc
    from .render.groundtruth import trace
    fine = _sized(spec, spec.width_px * supersample, spec.height_px * supersample)
    scene = mi.load_dict(_base_dict(fine, medium, 1))
    gt = trace(scene, sc.camera_geometry(fine), spec.tank.glass_ior, spec.tank.water_ior)
    del scene
    return eq1.LineOfSight.from_groundtruth(gt)


def eq1_frame(spec, medium, light, supersample: int = 4, nodes: int = eq1.DEFAULT_NODES,
              los: eq1.LineOfSight | None = None) -> np.ndarray:
    """Eq. 1 for ``spec``'s camera: (H, W, 4), each pixel the mean of supersample^2 ray evaluations."""
    from .render import scene as sc
    from .render import sensor
    los = los or line_of_sight(spec, medium, supersample)
    rwl, rr = sensor.scene_response(spec)
    x_max = 2.0 * float(np.linalg.norm([spec.tank.inner_width_m, spec.tank.inner_height_m, spec.tank.inner_depth_m]))
    kernel = eq1.SpectralKernel.build(medium, rwl, rr, x_max_m=x_max)
    cam = sc.camera_geometry(spec)
    S = eq1.evaluate_point(los, light, kernel, water_ior=spec.tank.water_ior, glass_ior=spec.tank.glass_ior,
                           air_ior=sc.AIR_IOR, camera_up=cam.up, nodes=nodes)
    H, W = spec.height_px, spec.width_px
    k = los.shape[0] // H
    return S.reshape(H, k, W, k, 4).mean(axis=(1, 3))


def render_mean_se(scene, seeds, spp):
    """Mean over independent seeds and the standard error of that mean, both (H, W, 4)."""
    from .render.stokes import render_stokes
    imgs = np.stack([render_stokes(scene, int(s), spp) for s in seeds])
    se = imgs.std(axis=0, ddof=1) / np.sqrt(len(seeds)) if len(seeds) > 1 else np.zeros_like(imgs[0])
    return imgs.mean(axis=0), se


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
    from .medium import coefficients
    spec = _sized(spec, st.width_px, st.height_px)
    med = coefficients(spec, dose_ml)
    t0 = time.perf_counter()
    E = eq1_frame(spec, med, light, st.supersample, st.nodes)
    t_eq1 = time.perf_counter() - t0
    seeds = [st.seed + 1000 * i for i in range(st.n_seeds)]
    scene = point_scene(spec, med, light, SINGLE_SCATTER_MAX_DEPTH, st.spp_single)
    t0 = time.perf_counter()
    R, se = render_mean_se(scene, seeds, st.spp_single)
    t_single = time.perf_counter() - t0
    del scene
    t0 = time.perf_counter()
    if st.spp_full > 0:
        scene = point_scene(spec, med, light, -1, st.spp_full)
        F, _ = render_mean_se(scene, seeds, st.spp_full)
        del scene
    else:                                  # spp_full = 0: no full render (tests of Eq. 1 alone)
        F = np.zeros_like(R)
    t_full = time.perf_counter() - t0
    ag = agreement(E, R, se)
    mask, rel, r0 = ag.pop("mask"), ag.pop("rel"), R[..., 0]
    excess = np.divide(F[..., 0], r0, out=np.zeros_like(r0), where=r0 > 0)
    dop_e, dop_r = eq1.dop(E), eq1.dop(R)
    return DoseResult(
        dose_ml=float(dose_ml), sigma_s_550_per_m=med.at("sigma_s_per_m", 550.0),
        sigma_t_550_per_m=med.at("sigma_s_per_m", 550.0) + med.at("sigma_a_per_m", 550.0),
        **ag, signal_fraction=float(mask.mean()),
        dop_eq1=frame_dop(E, mask), dop_single=frame_dop(R, mask), dop_full=frame_dop(F, mask),
        pixel_dop_mean_abs_diff=float(np.mean(np.abs(dop_r - dop_e)[mask])),
        ms_excess=float(F[..., 0][mask].sum() / r0[mask].sum()),
        ms_excess_p05=float(np.percentile(excess[mask], 5)), ms_excess_p95=float(np.percentile(excess[mask], 95)),
        render_single_s=t_single, render_full_s=t_full, eq1_s=t_eq1,
        maps={"eq1": E, "single": R, "full": F, "se": se, "mask": mask, "rel": rel,
              "dop_eq1": dop_e, "dop_single": dop_r, "dop_full": eq1.dop(F), "excess": excess})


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
    import mitsuba as mi
    from .materials import load_material
    from .render import scene as sc
    d = sc.scene_dict(spec, load_material(spec.object.material), medium, spp=spp)
    d[sc.OBJECT_ID] = dict(DUMMY_OBJECT)
    interior = d[sc.WATER_ID]["interior"]
    interior["albedo"] = sc._spectrum(0.0)
    interior["phase"] = {"type": "isotropic"}
    z_b, half = sc.backdrop_geometry(spec)
    T = mi.ScalarTransform4f
    d["sensor"] = {"type": "orthographic", "near_clip": 1e-4, "far_clip": 10.0,
                   "to_world": T().look_at(origin=[0.0, 0.0, z_b + 0.5 * spec.backdrop.gap_m], target=[0.0, 0.0, -1.0],
                                           up=[0.0, 1.0, 0.0]) @ T().scale([half, half, 1.0]),
                   "film": {"type": "hdrfilm", "width": int(n_px), "height": int(n_px), "rfilter": {"type": "box"},
                            "pixel_format": "rgb"},
                   "sampler": {"type": "independent", "sample_count": int(spp)}}
    from .render.stokes import render_stokes
    img = render_stokes(mi.load_dict(d), seed, spp)
    return np.maximum(img[..., 0], 0.0)


def rig_lights(spec, backdrop_radiance) -> "eq1.RigLights":
    from .render import scene as sc
    z_b, half = sc.backdrop_geometry(spec)
    lit, tank = spec.lighting, spec.tank
    return eq1.RigLights(
        inner_half_m=(0.5 * tank.inner_width_m, 0.5 * tank.inner_height_m, 0.5 * tank.inner_depth_m),
        wall_thickness_m=tank.wall_thickness_m, water_ior=tank.water_ior, glass_ior=tank.glass_ior,
        air_ior=sc.AIR_IOR, env_radiance=lit.radiance, panel_radiance=lit.ceiling_radiance,
        panel_height_m=lit.ceiling_height_m, panel_half_m=0.5 * lit.ceiling_size_m,
        backdrop_z_m=z_b, backdrop_half_m=half, backdrop_radiance=np.asarray(backdrop_radiance, float))


def rig_scene(spec, medium, backdrop_radiance, spp: int):
    """The object-free tank with the rig's own lights, rendered by ``simscatter_single`` (exactly one
    scattering event; the backdrop's radiance from the table)."""
    import mitsuba as mi
    from .materials import load_material
    from .render import scene as sc
    from .render import sensor, single
    sc.register_plugins()
    d = sc.scene_dict(spec, load_material(spec.object.material), medium, spp=spp)
    d[sc.OBJECT_ID] = dict(DUMMY_OBJECT)
    rwl, rr = sensor.scene_response(spec)
    _, half = sc.backdrop_geometry(spec)
    d["integrator"] = sensor.integrator_dict(single.integrator_dict("rig", backdrop_radiance, half), rwl, rr)
    d["sensor"]["sampler"]["type"] = "independent"
    return mi.load_dict(d)


def rig_kernel(spec, medium, x_max_m: float = RIG_X_MAX_M):
    from .render import sensor
    rwl, rr = sensor.scene_response(spec)
    return eq1.SpectralKernel.build(medium, rwl, rr, x_max_m=x_max_m, n_x=RIG_X_NODES, full=True)


def eq1_rig_frame(spec, medium, lights, supersample: int = 1, nodes: int = 8, n_dirs: int = eq1.WATER_DIR_NODES,
                  seed: int = 0, los=None, kernel=None) -> np.ndarray:
    """Eq. 1 with the rig's lights for ``spec``'s camera: (H, W, 4), supersample^2 rays per pixel."""
    from .render import scene as sc
    los = los or line_of_sight(spec, medium, supersample)
    kernel = kernel or rig_kernel(spec, medium)
    S = eq1.evaluate_rig(los, lights, kernel, camera_up=sc.camera_geometry(spec).up, nodes=nodes, n_dirs=n_dirs,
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
    from .medium import coefficients
    spec = _sized(spec, st.rig_width_px, st.rig_height_px)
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
    seeds = [st.seed + 1000 * i for i in range(st.n_seeds)]
    scene = rig_scene(spec, med, table, st.rig_spp)
    t0 = time.perf_counter()
    R, se = render_mean_se(scene, seeds, st.rig_spp)
    t_r = time.perf_counter() - t0
    del scene
    ag = agreement(E, R, se)
    mask, rel = ag.pop("mask"), ag.pop("rel")
    del ag["noise_ratio"]
    return RigDoseResult(
        dose_ml=float(dose_ml), sigma_t_550_per_m=med.at("sigma_s_per_m", 550.0) + med.at("sigma_a_per_m", 550.0),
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
    medium's grid, and a bright flat panel just behind the back wall covering the view."""
    import mitsuba as mi
    from .render import scene as sc
    d = _base_dict(spec, medium, spp)
    T = mi.ScalarTransform4f
    z = -(0.5 * spec.tank.inner_depth_m + spec.tank.wall_thickness_m + 0.005)
    half = [0.45 * spec.tank.inner_width_m, 0.45 * spec.tank.inner_height_m, 1.0]
    d["panel"] = {"type": "rectangle", "to_world": T().translate([0.0, 0.0, z]).scale(half),
                  "emitter": {"type": "area", "radiance": {"type": "spectrum", "value": PANEL_RADIANCE}}}
    interior = d[sc.WATER_ID]["interior"]
    sig = np.asarray(sigma_t_per_m, float)
    interior["sigma_t"] = sc._regular(medium.wavelength_nm, sig) if np.any(sig > 0) else sc._spectrum(0.0)
    interior["albedo"] = sc._spectrum(0.0)
    interior["phase"] = {"type": "isotropic"}
    return mi.load_dict(d)


def beer_lambert(spec, st: Settings, taus=None, spectral=False, dose_ml=None) -> list[BeerLambertRow]:
    """render(tau)/render(clear) against exp(-sigma_t d). ``spectral``: the emulsion's sigma_t(lambda)
    at the highest dose scaled to tau at 550 nm across the tank; otherwise a flat sigma_t = c."""
    from .medium import coefficients
    from .render import sensor
    spec = _sized(spec, st.bl_width_px, st.bl_height_px, **{"render.max_depth": -1})
    dose = dose_ml if dose_ml is not None else max(spec.medium.dose_levels_ml)
    med = coefficients(spec, dose)
    wl = np.asarray(med.wavelength_nm, float)
    shape = np.asarray(med.sigma_t_per_m, float) if spectral else np.ones_like(wl)
    shape = shape / np.interp(550.0, wl, shape)
    rwl, rr = sensor.scene_response(spec)
    grid, w = eq1.response_weights(wl, rwl, rr)
    shape_f = np.interp(grid, wl, shape)
    d_m = line_of_sight(spec, med, 1).path_m.reshape(spec.height_px, spec.width_px)
    seeds = [st.seed + 1000 * i for i in range(st.bl_seeds)]
    clear = panel_scene(spec, med, np.zeros_like(wl), st.bl_spp)
    R0, _ = render_mean_se(clear, seeds[:1], st.bl_spp)
    del clear
    r0 = R0[..., 0]
    lit = r0 > 0.5 * r0.max()
    rows = []
    for tau in (taus if taus is not None else (st.bl_spectral_taus if spectral else st.bl_taus)):
        c = float(tau) / spec.tank.inner_depth_m       # sigma_t at 550 nm [1/m]
        scene = panel_scene(spec, med, c * shape, st.bl_spp)
        t0 = time.perf_counter()
        from .render.stokes import render_stokes
        sums = np.array([render_stokes(scene, s, st.bl_spp)[..., 0][lit].sum() for s in seeds])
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
    """analyzer_images against I_t = S0 [(k1 + k2)/2 + (k1 - k2)/2 p cos 2(t - psi)], k1 = 1,
    k2 = 1/ER (Malus' law for a partial polarizer, Born & Wolf sect. 1.4; Collett 2005 ch. 4),
    for random partially polarized Stokes vectors (degree p, angle psi)."""
    from .camera import ANGLES_DEG, analyzer_images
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
        got = analyzer_images(stokes, er)
        rows.append({"extinction_ratio": float(er), "max_abs_err": float(np.max(np.abs(got - ref))),
                     "max_rel_err": float(np.max(np.abs(got - ref) / np.maximum(ref, 1e-12)))})
    return rows


# ----------------------------------------------------------------------------------------------
# Timing and the report

def time_full_frame(spec, dose_ml, light, nodes=eq1.DEFAULT_NODES) -> dict:
    """Eq. 1 on the rig's full 1224 x 1024 frame (one ray per pixel): trace and evaluation times."""
    from .medium import coefficients
    med = coefficients(spec, dose_ml)
    full = _sized(spec, spec.camera.sensor_width_px // 2, spec.camera.sensor_height_px // 2)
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

    from .capture import capture
    from .descatter.methods import schechner_karpel, schechner_karpel_estimate
    from .descatter.truth import compute_truth, response_weighted_transmission
    from .materials import load_material
    from .medium import coefficients
    from .render import sensor
    from . import polar
    sp = _sized(spec, st.sk_width_px, st.sk_height_px, **{"object.shape": shape, "camera.noise": "off"})
    mat = load_material(sp.object.material)
    cap, _ = capture(sp, mat, "front", dose_ml, k=1, seed=st.seed, spp=st.sk_spp, clean_reference=False)
    gain = cap.metadata["sensor"]["gain_per_radiance"]
    tr = compute_truth(sp, mat, "front", dose_ml, seed=st.seed, spp=int(cap.metadata["spp"]), gain=gain)
    gt = cap.ground_truth
    mask = gt.mask
    background = ~ndimage.binary_dilation(mask, iterations=max(2, st.sk_width_px // 24))  # away from the object's halo
    est = schechner_karpel_estimate(cap.images, background)
    _, t_est, b_est = schechner_karpel(cap.images, estimate=est, return_maps=True)
    medium = coefficients(sp, dose_ml)
    rwl, rr = sensor.scene_response(sp)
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


def _atomic_write(path: Path, writer):
    with atomic_path(path) as tmp:
        writer(tmp)


def _write_csv(path: Path, rows: list[dict]):
    def w(tmp):
        with open(tmp, "w", newline="") as f:
            out = csv.DictWriter(f, fieldnames=list(rows[0]))
            out.writeheader()
            for r in rows:
                out.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    _atomic_write(path, w)


def _plot_dose(path: Path, r: DoseResult):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    m = r.maps
    panels = [("Eq. 1 S0", m["eq1"][..., 0], "viridis", None), ("single-scatter render S0", m["single"][..., 0], "viridis", None),
              ("rel. error (render - Eq.1)/Eq.1", np.where(m["mask"], m["rel"], np.nan), "RdBu_r", (-0.1, 0.1)),
              ("DoP Eq. 1", m["dop_eq1"], "magma", (0, 1)), ("DoP single render", m["dop_single"], "magma", (0, 1)),
              ("DoP full render", m["dop_full"], "magma", (0, 1)),
              ("MS excess full/single", np.where(m["mask"], m["excess"], np.nan), "plasma", None),
              ("full render S0", m["full"][..., 0], "viridis", None)]
    fig, axes = plt.subplots(2, 4, figsize=(15, 6))
    vmax = max(m["eq1"][..., 0].max(), m["single"][..., 0].max())
    for ax, (title, img, cmap, lim) in zip(axes.ravel(), panels):
        if lim is None and "S0" in title and "full" not in title:
            lim = (0, vmax)
        im = ax.imshow(img, cmap=cmap, vmin=lim[0] if lim else None, vmax=lim[1] if lim else None)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
        fig.colorbar(im, ax=ax, fraction=0.04)
    fig.suptitle(f"{r.dose_ml:g} ml: mean |rel err| {100 * r.mean_rel_err:.2f}% (noise alone {100 * r.noise_mean_rel_err:.2f}%), "
                 f"DoP {r.dop_single:.3f} vs {r.dop_eq1:.3f}, MS excess {r.ms_excess:.2f}x")
    fig.tight_layout()
    _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)


def _plot_summary(path: Path, results: list[DoseResult], bl: list[BeerLambertRow]):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    doses = [r.dose_ml for r in results]
    fig, ax = plt.subplots(1, 4, figsize=(17, 4))
    ax[0].plot(doses, [100 * r.mean_rel_err for r in results], "o-", label="mean |rel err|")
    ax[0].plot(doses, [100 * r.p95_rel_err for r in results], "s-", label="95th percentile")
    ax[0].plot(doses, [100 * r.noise_mean_rel_err for r in results], "k--", label="MC noise alone (mean)")
    ax[0].axhline(3.0, color="r", lw=0.8)
    ax[0].set(xlabel="dose [ml]", ylabel="%", title="single-scatter render vs Eq. 1 (S0)")
    ax[0].legend(fontsize=8)
    ax[1].plot(doses, [r.dop_eq1 for r in results], "o-", label="Eq. 1")
    ax[1].plot(doses, [r.dop_single for r in results], "x--", label="single-scatter render")
    ax[1].plot(doses, [r.dop_full for r in results], "s-", label="full render")
    ax[1].set(xlabel="dose [ml]", ylabel="DoP", title="DoP of the backscatter (frame)")
    ax[1].legend(fontsize=8)
    ax[2].plot(doses, [r.ms_excess for r in results], "o-")
    ax[2].fill_between(doses, [r.ms_excess_p05 for r in results], [r.ms_excess_p95 for r in results], alpha=0.3,
                       label="5-95% of pixels")
    ax[2].set(xlabel="dose [ml]", ylabel="full / single", title="multiple-scattering excess")
    ax[2].legend(fontsize=8)
    for spectral, mk in ((False, "o"), (True, "s")):
        rows = [b for b in bl if b.spectral == spectral]
        if rows:
            ax[3].errorbar([b.tau_550 for b in rows], [100 * b.rel_err for b in rows],
                           yerr=[200 * b.rel_se for b in rows], fmt=mk, capsize=3,
                           label="spectral sigma_t" if spectral else "flat sigma_t")
    ax[3].axhline(1.0, color="r", lw=0.8)
    ax[3].axhline(-1.0, color="r", lw=0.8)
    ax[3].set(xlabel="optical depth tau (550 nm)", ylabel="rendered / exp(-c d) - 1 [%]", title="Beer-Lambert (2 SE bars)")
    ax[3].legend(fontsize=8)
    fig.tight_layout()
    _atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=90, format="png"))
    plt.close(fig)


#: a smoke run (``simscatter validate --quick``, tests): tiny frames, few samples
QUICK = Settings(width_px=16, height_px=14, spp_single=1024, spp_full=64, n_seeds=2, bl_taus=(1.0,),
                 bl_spectral_taus=(), bl_width_px=8, bl_height_px=7, bl_spp=256, bl_seeds=2, frame_timing=False,
                 sk_width_px=24, sk_height_px=20, sk_spp=16, rig_width_px=10, rig_height_px=8, rig_spp=256,
                 rig_nodes=4, rig_dirs=192, rig_backdrop_px=12, rig_backdrop_spp=64)

DOSE_FIELDS = [f for f in DoseResult.__dataclass_fields__ if f != "maps"]
RIG_FIELDS = [f for f in RigDoseResult.__dataclass_fields__ if f != "maps"]


def run_suite(spec, out_dir, st: Settings = Settings(), log=print, progress=None) -> dict:
    """Run everything and write ``out_dir``/{report.md, eq1_per_dose.csv, beer_lambert.csv, malus.csv,
    summary.png, dose_<ml>.png, results.json}. Files are written only after all checks ran.
    ``progress``: a :class:`simscatter.progress.Progress`, told after each check (stderr only)."""
    _setup()
    from .render import variant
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
    rig = []
    for dose in (doses if st.rig_spp else []):
        r = compare_rig_dose(spec, dose, st)
        step(f"rig lights at {dose:g} ml")
        log(f"  rig lights {dose:g} ml: mean |rel err| {100 * r.mean_rel_err:.2f}%  p95 {100 * r.p95_rel_err:.2f}%  "
            f"DoP {r.dop_render:.3f} vs Eq.1 {r.dop_eq1:.3f}  Eq. 1 {r.eq1_s:.1f} s")
        rig.append(r)
    out = Path(out_dir)
    _write_csv(out / "eq1_per_dose.csv", [{k: getattr(r, k) for k in DOSE_FIELDS} for r in results])
    _write_csv(out / "beer_lambert.csv", [asdict(b) for b in bl])
    _write_csv(out / "malus.csv", malus)
    if sk:
        _write_csv(out / "schechner_karpel.csv", sk)
    if rig:
        _write_csv(out / "eq1_rig_lights.csv", [{k: getattr(r, k) for k in RIG_FIELDS} for r in rig])
    for r in results:
        _plot_dose(out / f"dose_{r.dose_ml:g}ml.png", r)
    _plot_summary(out / "summary.png", results, bl)
    v = variant.setup()
    meta = {"scene": spec.name, "light_position_m": list(light.position_m), "light_intensity_w_per_sr": light.intensity_w_per_sr,
            "settings": asdict(st), "single_scatter_max_depth": SINGLE_SCATTER_MAX_DEPTH, "variant": v.variant,
            "mitsuba": v.mitsuba_version, "full_frame_timing": timing}
    _atomic_write(out / "results.json", lambda tmp: Path(tmp).write_text(json.dumps(
        meta | {"doses": [{k: getattr(r, k) for k in DOSE_FIELDS} for r in results],
                "beer_lambert": [asdict(b) for b in bl], "malus": malus, "schechner_karpel": sk,
                "rig_lights": [{k: getattr(r, k) for k in RIG_FIELDS} for r in rig]},
        indent=2, default=float) + "\n"))
    _atomic_write(out / "report.md", lambda tmp: Path(tmp).write_text(
        _markdown(spec, light, st, results, bl, malus, timing, v, sk, rig)))
    return {"doses": results, "beer_lambert": bl, "malus": malus, "timing": timing, "schechner_karpel": sk,
            "rig_lights": rig}


def _rig_markdown(st, rig) -> list[str]:
    L = ["\n## 5. Eq. 1 with the rig's own lights\n"]
    L.append(f"Object-free tank lit as in a capture: the uniform environment, the ceiling panel (null BSDF: its radiance "
             f"adds to the environment behind it, tests/test_eq1.py) and the backdrop, {st.rig_width_px}x{st.rig_height_px} px. "
             "**Eq. 1** (`eq1.evaluate_rig`): at each of "
             f"{st.rig_nodes} Gauss-Legendre nodes along each refracted pixel ray, {st.rig_dirs} incident directions (two "
             "strata, the cap that sees the panel denser, a randomly shifted Fibonacci lattice per node); each traced back "
             "to the wall it meets, through the glass slab (Fresnel for s and p, the slab's internal reflections summed), "
             "total internal reflection and the partially reflected branches followed until their weight is below 0.5%, "
             "the radiance outside the exit ray (backdrop, environment, panel), exp(-sigma_t) over the whole in-water path, "
             "the full Mie matrix (s11, s12, s33, s34) with the Stokes rotations, and the front wall and response "
             "weighting of section 1. **Render** (`simscatter_single`, `render/single.py`): Mitsuba's walls, phase "
             "function and medium, exactly one scattering event on the first stretch of water (its point-light mode agrees "
             "with volpath `max_depth` 4), the scattered direction from a phase/uniform/panel-cone mixture, then out "
             f"through the walls with attenuation only; {st.n_seeds} seeds x {st.rig_spp} spp. Both take the backdrop's "
             "radiance from one table per dose (`validate.measure_backdrop`: an orthographic render of the backdrop under "
             "the rig's lights with water that only absorbs, so that light has not scattered), treated as unpolarized and "
             "direction-independent: that approximation is shared, so it is not tested here. Pixels with enough signal as "
             "in section 1.\n")
    L.append("| dose ml | sigma_t(550) 1/m | pixels | mean rel err | p95 rel err | noise alone | bias (sum) | DoP Eq.1 | DoP render "
             "| \\|dDoP\\| | panel share | backdrop share | Eq. 1 time |")
    L.append("|---" * 13 + "|")
    for r in rig:
        L.append(f"| {r.dose_ml:g} | {r.sigma_t_550_per_m:.3f} | {r.n_pixels} | {100 * r.mean_rel_err:.2f}% | "
                 f"{100 * r.p95_rel_err:.2f}% | {100 * r.noise_mean_rel_err:.2f}% | {100 * r.bias:+.2f}% | {r.dop_eq1:.4f} | "
                 f"{r.dop_render:.4f} | {r.dop_diff:.4f} | {100 * r.panel_share:.0f}% | {100 * r.backdrop_share:.0f}% | "
                 f"{r.eq1_s:.1f} s |")
    ok_err = all(r.mean_rel_err <= 0.03 for r in rig)
    ok_dop = all(r.dop_diff <= 0.02 for r in rig)
    L.append(f"\nTarget mean relative error <= 3% at every dose: **{'met' if ok_err else 'NOT met'}**; DoP within 0.02: "
             f"**{'met' if ok_dop else 'NOT met'}**. The per-pixel error includes the render's noise (*noise alone*) and "
             "Eq. 1's own quadrature noise (about 1% per pixel at 6 x 512 directions); *bias (sum)* is the frame-level "
             "model error. *Panel/backdrop share*: the part of Eq. 1's S0 lost when that light is left out. "
             "Numbers: [eq1_rig_lights.csv](eq1_rig_lights.csv).\n")
    return L


def _markdown(spec, light, st, results, bl, malus, timing, v, sk=(), rig=()) -> str:
    L = []
    L.append(f"# Physics validation: scene `{spec.name}`\n")
    L.append(f"Generated by `simscatter validate` ({v.variant}, Mitsuba {v.mitsuba_version}); regenerate with "
             "`make validate`. Seeds: " + ", ".join(str(st.seed + 1000 * i) for i in range(st.n_seeds)) + ".\n")
    L.append("## 1. Eq. 1 (single scattering) vs renders, point light in the water\n")
    L.append(f"Object-free tank, environment and ceiling off, an isotropic point light of "
             f"{light.intensity_w_per_sr:g} W/sr at {tuple(round(x, 4) for x in light.position_m)} m (tank frame). "
             f"{st.width_px}x{st.height_px} px. Single-scatter render: volpath `max_depth` = {SINGLE_SCATTER_MAX_DEPTH} "
             f"(depth 3 is exactly 0: the two front-wall interfaces count), {st.n_seeds} seeds x {st.spp_single} spp; "
             f"full render: unlimited depth, {st.n_seeds} x {st.spp_full} spp. Eq. 1: {st.nodes} Gauss-Legendre nodes "
             f"along each refracted pixel ray, {st.supersample}x{st.supersample} rays per pixel (the render's box filter), "
             "Mie s11/s12 and the response weighting on a 1 nm grid, Fresnel transmission Mueller matrices of the "
             "front wall and the (n_air/n_water)^2 radiance factor.\n")
    L.append(f"**Pixels with enough signal**: Eq. 1's S0 above {SIGNAL_FRACTION:g} x the frame median and the "
             f"single-scatter render's relative Monte Carlo standard error (from the {st.n_seeds} seeds) below "
             f"{100 * MAX_REL_SE:g}%. The per-pixel error includes that noise: the column *noise alone* is the mean "
             "|error| the noise by itself would give (sqrt(2/pi) x rms relative SE); *noise ratio* = rms relative error / rms "
             "relative SE is about 1 when the two agree within the noise (a model error shows as > 1).\n")
    L.append("| dose ml | sigma_t(550) 1/m | pixels | mean rel err | p95 rel err | noise alone | bias (sum) | noise ratio "
             "| DoP Eq.1 | DoP single | \\|dDoP\\| | DoP full | MS excess full/single (5-95% px) |")
    L.append("|---" * 13 + "|")
    for r in results:
        L.append(f"| {r.dose_ml:g} | {r.sigma_t_550_per_m:.3f} | {r.n_pixels} ({100 * r.signal_fraction:.0f}%) | "
                 f"{100 * r.mean_rel_err:.2f}% | {100 * r.p95_rel_err:.2f}% | {100 * r.noise_mean_rel_err:.2f}% | "
                 f"{100 * r.bias:+.2f}% | {r.noise_ratio:.2f} | {r.dop_eq1:.4f} | {r.dop_single:.4f} | {r.dop_diff:.4f} | "
                 f"{r.dop_full:.4f} | {r.ms_excess:.3f} ({r.ms_excess_p05:.2f}-{r.ms_excess_p95:.2f}) |")
    ok_err = all(r.mean_rel_err <= 0.03 for r in results)
    ok_dop = all(r.dop_diff <= 0.02 for r in results)
    grows = all(b.ms_excess > a.ms_excess for a, b in zip(results, results[1:]))
    L.append("")
    L.append(f"- Target mean relative error <= 3% at every dose: **{'met' if ok_err else 'NOT met'}**; "
             f"backscatter DoP within 0.02: **{'met' if ok_dop else 'NOT met'}**.")
    if results:
        L.append(f"- The multiple-scattering excess grows with dose: **{'yes' if grows else 'no'}**, from "
                 f"{results[0].ms_excess:.2f}x at {results[0].dose_ml:g} ml to {results[-1].ms_excess:.2f}x at "
                 f"{results[-1].dose_ml:g} ml (full includes single scattering after reflections at the back wall, "
                 "which Eq. 1 leaves out, as it leaves out all multiple scattering). Multiple scattering changes the "
                 f"DoP from {results[-1].dop_eq1:.3f} (Eq. 1) to {results[-1].dop_full:.3f} at {results[-1].dose_ml:g} ml.")
    L.append("- Maps per dose: " + ", ".join(f"[{r.dose_ml:g} ml](dose_{r.dose_ml:g}ml.png)" for r in results)
             + "; summary plots: [summary.png](summary.png); numbers: [eq1_per_dose.csv](eq1_per_dose.csv).\n")
    if timing:
        L.append(f"Eq. 1 on a full {timing['width_px']}x{timing['height_px']} frame ({timing['nodes']} nodes, one ray per "
                 f"pixel): line-of-sight trace {timing['trace_s']:.2f} s, evaluation {timing['eval_s']:.2f} s; halving "
                 f"the nodes changes S0 by at most {100 * timing['max_rel_change_half_nodes']:.3g}% of the frame maximum.\n")
    L.append("## 2. Beer-Lambert through the tank\n")
    L.append(f"A flat panel (radiance {PANEL_RADIANCE:g}) just behind the back wall, water with albedo 0 (only unscattered "
             "light arrives), {0}x{1} px, {2} seeds x {3} spp. Rendered = sum render(tau) / sum render(clear water) "
             "over the panel's pixels (the walls' Fresnel factors cancel); expected = the same ratio of "
             "render(clear) x the response-weighted exp(-sigma_t(lambda) d) per pixel, d = that pixel's water path "
             "(0.300-0.309 m). tau = sigma_t(550 nm) x inner depth. *Flat*: a spectrally flat sigma_t = c. "
             "*Spectral*: the emulsion's sigma_t(lambda) at the highest dose, scaled.\n".format(
                 st.bl_width_px, st.bl_height_px, st.bl_seeds, st.bl_spp))
    L.append("| tau | sigma_t | rendered | expected | error | SE |")
    L.append("|---|---|---|---|---|---|")
    for b in bl:
        L.append(f"| {b.tau_550:g} | {'spectral' if b.spectral else 'flat'} | {b.rendered:.5f} | {b.expected:.5f} | "
                 f"{100 * b.rel_err:+.3f}% | {100 * b.rel_se:.3f}% |")
    ok_bl = all(abs(b.rel_err) <= 0.01 for b in bl if not b.spectral)
    L.append(f"\nTarget within 1% over tau 0.1-5 (flat): **{'met' if ok_bl else 'NOT met'}**. With a spectral sigma_t, "
             "Mitsuba's hero-wavelength distance sampling weights the other wavelengths by exp(-(sigma_t(l) - "
             "sigma_t(l0)) d), which is unbiased but heavy-tailed at large tau, hence the larger SE there.\n")
    L.append("## 3. Malus' law for the camera model\n")
    L.append("`camera.analyzer_images` against I_t = S0 [(k1 + k2)/2 + (k1 - k2)/2 p cos 2(t - psi)], k1 = 1, "
             "k2 = 1/ER, over 200 random partially polarized inputs at t = 0, 45, 90, 135 deg.\n")
    L.append("| extinction ratio | max abs error | max rel error |")
    L.append("|---|---|---|")
    for m in malus:
        L.append(f"| {m['extinction_ratio']:g} | {m['max_abs_err']:.2e} | {m['max_rel_err']:.2e} |")
    if sk:
        L.append("\n## 4. Schechner-Karpel quantities from a synthetic capture\n")
        L.append(f"A resin sphere in the rig with its own lights (ambient + ceiling panel), {st.sk_width_px}x"
                 f"{st.sk_height_px} px, {st.sk_spp} spp, sensor noise off. Estimated as "
                 "`descatter.methods.schechner_karpel` does (B_inf, p_scat and the AoP from object-free pixels away "
                 "from the object, then t = 1 - B / B_inf with B = polarization difference / p_scat); true values from "
                 "the oracle's renders (`descatter/truth.py`): t = direct transmission of each object pixel's water "
                 "path (t_object: with forward scattering), B = the veiling light in front of the object (object made "
                 "a perfect absorber), B_inf = object-free B / (1 - t_bg), t_bg = the direct transmission of the whole "
                 "tank depth there (SK assumes t_bg = 0). B in S0 units.\n")
        L.append("| dose ml | B_inf est | B_inf true | est/true | t_bg | p_scat est | p_scat true (B on object) "
                 "| t est | t true | t_object | mean \\|t err\\| | B est | B true | B mean rel err |")
        L.append("|---" * 14 + "|")
        for r in sk:
            L.append(f"| {r['dose_ml']:g} | {r['b_inf_est']:.4f} | {r['b_inf_true']:.4f} | {r['b_inf_ratio']:.3f} | "
                     f"{r['t_bg_mean']:.3f} | {r['p_scat_est']:.3f} | {r['p_scat_true']:.3f} | {r['t_est_mean']:.3f} | "
                     f"{r['t_true_mean']:.3f} | {r['t_object_mean']:.3f} | {r['t_mean_abs_err']:.3f} | "
                     f"{r['b_est_mean']:.4f} | {r['b_true_mean']:.4f} | {100 * r['b_mean_rel_err']:.1f}% |")
        L.append("\nNumbers: [schechner_karpel.csv](schechner_karpel.csv).\n")
    if rig:
        L += _rig_markdown(st, rig)
    return "\n".join(L) + "\n"
