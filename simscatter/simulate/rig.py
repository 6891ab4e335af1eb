"""The object-free tank: the scenes the physics validation renders (:mod:`simscatter.validate`).

Each takes the spec and the medium it renders (a dose's :class:`simscatter.medium.MediumCoefficients`,
or one whose sigma_t a check sets itself) and returns a loaded scene; the Mitsuba parts are in
:mod:`simscatter.render.scene`. The object is replaced by a dummy far below the tank.
"""
from __future__ import annotations

import numpy as np

from .. import eq1
from ..camera import camera_geometry
from ..geometry import backdrop_geometry


def sized(spec, width_px: int, height_px: int, **overrides):
    """``spec`` rendered at width x height px (plus any other ``section.key`` overrides)."""
    return spec.with_overrides({"render.width_px": int(width_px), "render.height_px": int(height_px)} | overrides)


def seeds(first: int, n: int) -> list[int]:
    """The render seeds of ``n`` independent renders: first + 1000 i (stored with every result)."""
    return [int(first) + 1000 * i for i in range(int(n))]


def point_light_scene(spec, medium, light: eq1.PointLight, max_depth: int, spp: int, integrator: str = "volpath"):
    """The object-free tank lit only by ``light`` in the water (environment and ceiling off).
    ``integrator`` "volpath": its ``max_depth`` isolates single scattering, and a point light in the
    water is found only by its next-event estimation (simscatter_tank samples the ceiling panel,
    which this scene does not have); "single": ``simscatter_single`` in its point-light mode."""
    from ..render import scene as sc
    d = sc.object_free_dict(spec.with_overrides({"render.max_depth": int(max_depth), "render.integrator": "volpath"}),
                            medium, spp, lights=False)
    d["light"] = sc.point_light_dict(light.position_m, light.intensity_w_per_sr)
    if integrator == "single":
        d["integrator"] = sc.single_scatter_integrator(spec, "point")
    elif integrator != "volpath":
        raise ValueError(f"integrator = {integrator!r}: 'volpath' or 'single'")
    return sc.load(d)


def line_of_sight(spec, medium, supersample: int = 1) -> eq1.LineOfSight:
    """Eq. 1's line of sight of ``spec``'s camera, ``supersample``^2 pixel-centre rays per pixel,
    traced through the walls of the object-free tank."""
    from ..render import scene as sc
    from ..render.groundtruth import trace
    fine = sized(spec, spec.width_px * supersample, spec.height_px * supersample)
    scene = sc.load(sc.object_free_dict(fine, medium, 1, lights=False))
    gt = trace(scene, camera_geometry(fine), spec.tank.glass_ior, spec.tank.water_ior)
    del scene
    return eq1.LineOfSight.from_groundtruth(gt)


def backdrop_scene(spec, medium, n_px: int, spp: int):
    """The rig's lights, volpath with the scene's depth, water that only absorbs (albedo 0, the
    medium's sigma_t), and an orthographic camera between the tank and the backdrop looking at it:
    (n_px, n_px) over the backdrop, row 0 at +y."""
    from ..render import scene as sc
    d = sc.object_free_dict(spec, medium, spp)
    sc.absorbing_water(d)
    z_b, half = backdrop_geometry(spec)
    d["sensor"] = sc.orthographic_sensor(z_b + 0.5 * spec.backdrop.gap_m, half, n_px, spp)
    return sc.load(d)


def single_scatter_scene(spec, medium, backdrop_radiance, spp: int):
    """The object-free tank with the rig's own lights, rendered by ``simscatter_single`` (exactly one
    scattering event; the backdrop's radiance from the table ``backdrop_radiance``)."""
    from ..render import scene as sc
    d = sc.object_free_dict(spec, medium, spp)
    d["integrator"] = sc.single_scatter_integrator(spec, "rig", backdrop_radiance)
    d["sensor"]["sampler"]["type"] = "independent"
    return sc.load(d)


def furnace_scene(spec, medium, sigma_t_per_m: float, spp: int):
    """A white furnace: the object-free tank without its backdrop, water that scatters and never
    absorbs (albedo 1, spectrally flat ``sigma_t_per_m``, the medium's phase function), the scene's
    lights (give it only a uniform environment and index-matched walls: every pixel sees it)."""
    from ..render import scene as sc
    d = sc.object_free_dict(spec, medium, spp)
    d.pop(sc.BACKDROP_ID)
    sc.scattering_water(d, sigma_t_per_m)
    return sc.load(d)


def panel_scene(spec, medium, sigma_t_per_m, spp: int, radiance: float):
    """Object-free tank, lights off, water that only absorbs (albedo 0) with the given spectral sigma_t
    on the medium's grid, and a flat emitter of ``radiance`` just behind the back wall covering the view."""
    from ..render import scene as sc
    d = sc.object_free_dict(spec, medium, spp, lights=False)
    z = -(0.5 * spec.tank.inner_depth_m + spec.tank.wall_thickness_m + 0.005)
    d["panel"] = sc.emitting_rectangle(z, (0.45 * spec.tank.inner_width_m, 0.45 * spec.tank.inner_height_m, 1.0),
                                       radiance)
    sc.absorbing_water(d, medium.wavelength_nm, sigma_t_per_m)
    return sc.load(d)


def render_mean_se(scene, seed_list, spp):
    """Mean over independent seeds and the standard error of that mean, both (H, W, 4)."""
    from ..render.stokes import render_stokes
    imgs = np.stack([render_stokes(scene, int(s), spp) for s in seed_list])
    se = imgs.std(axis=0, ddof=1) / np.sqrt(len(seed_list)) if len(seed_list) > 1 else np.zeros_like(imgs[0])
    return imgs.mean(axis=0), se
