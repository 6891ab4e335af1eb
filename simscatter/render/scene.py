"""Spec + material + medium + object mesh -> a Mitsuba scene (a plain dict until it is loaded).

World frame = tank frame: origin at the tank centre, +y up, +z towards the camera, metres.
The tank is two nested smooth dielectric boxes: air|glass (outer faces) and glass|water (inner
faces, whose interior is the homogeneous medium). Light comes from a constant environment outside
the tank and, optionally, a ceiling panel above it. Smooth glass is a delta BSDF, so Mitsuba's own
next-event estimation cannot pass it: volpath finds both only by path sampling; ``simscatter_tank``
(:mod:`.tank`) connects the panel through the walls. Both are large: a small bright lamp would be
found by few paths and be noisy. The scenes are composed in :mod:`simscatter.simulate`.
"""
from __future__ import annotations

import numpy as np
import trimesh

from ..camera import LUMINANCE_RESPONSE, camera_geometry, scene_response
from ..config import SceneSpec
from ..geometry import (  # noqa: F401 (AIR_IOR, BACKDROP_IOR, the ids: re-exported)
    AIR_IOR,
    BACKDROP_ID,
    BACKDROP_IOR,
    CEILING_ID,
    GLASS_ID,
    OBJECT_ID,
    WATER_ID,
    backdrop_geometry,
    place_object,
)
from ..materials import MaterialSpec, bsdf_dict, check_scene_dict
from ..medium import MediumCoefficients
from ..spectra import radiance_dict
from . import phase, sensor, tank
from ..spectra import LUMINANCE



def _mitsuba_mesh(mesh: trimesh.Trimesh, bsdf: dict, vertex_rgb: np.ndarray | None = None,
                  emitter: dict | None = None):
    """The object as a Mitsuba mesh. With ``vertex_rgb`` (linear albedo per vertex), its diffuse
    albedo is that colour's luminance, interpolated over the faces: a ``blendbsdf`` of the material
    with albedo 0 and 1 weighted by it (pplastic is linear in its albedo and cannot take a
    ``mesh_attribute`` texture itself, which has no mean())."""
    import mitsuba as mi
    props = mi.Properties()
    if vertex_rgb is not None:
        bsdf = {"type": "blendbsdf", "weight": {"type": "mesh_attribute", "name": "vertex_albedo"},
                "bsdf_0": dict(bsdf, diffuse_reflectance={"type": "spectrum", "value": 0.0}),
                "bsdf_1": dict(bsdf, diffuse_reflectance={"type": "spectrum", "value": 1.0})}
        check_scene_dict({"bsdf": bsdf}, "object")
    props["bsdf"] = mi.load_dict(bsdf)
    if emitter is not None:
        props["emitter"] = mi.load_dict(emitter)
    v = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    f = np.ascontiguousarray(mesh.faces, dtype=np.uint32)
    n = np.ascontiguousarray(mesh.vertex_normals, dtype=np.float32)
    out = mi.Mesh(OBJECT_ID, len(v), len(f), props, True, False)
    params = mi.traverse(out)
    for key, data in (("vertex_positions", v), ("faces", f), ("vertex_normals", n)):
        params[key] = type(params[key])(data.ravel())  # Float/UInt32 in JIT, ArrayXf/ArrayXu in scalar
    params.update()
    if vertex_rgb is not None:
        grey = np.clip(np.asarray(vertex_rgb) @ LUMINANCE, 0.0, 1.0)  # what a monochrome camera sees
        out.add_attribute("vertex_albedo", 1, type(params["vertex_positions"])(np.ascontiguousarray(grey, np.float32)))
    return out


def _spectrum(v: float) -> dict:
    return {"type": "spectrum", "value": float(v)}


def _regular(wavelength_nm, values) -> dict:
    """A spectrum sampled on a regular wavelength grid [nm]."""
    wl = np.asarray(wavelength_nm, float)
    if not np.any(np.asarray(values, float)):
        return _spectrum(0.0)  # Mitsuba refuses an all-zero regular spectrum (clear water's albedo)
    return {"type": "regular", "wavelength_min": float(wl[0]), "wavelength_max": float(wl[-1]),
            "values": ", ".join(repr(float(v)) for v in np.asarray(values, float))}


def phase_dict(medium: MediumCoefficients) -> dict:
    """The Mitsuba phase function of the medium: ``simscatter_mie`` with its Mie table, an isotropic
    placeholder for clear water (nothing scatters), or Henyey-Greenstein (``medium.phase = "hg"``)."""
    if medium.phase_model == "mie":
        table = medium.phase_table
        return phase.mie_props(table) if table is not None else {"type": "isotropic"}
    return {"type": "hg", "g": medium.phase_g}


def _integrator(spec: SceneSpec) -> dict:
    """The scene's integrator (``render.integrator``: simscatter_tank, or Mitsuba's volpath as the
    reference) inside the sensor's spectral response. The scalar variant would call Python
    integrators once per lane (16x slower at dose 0): there volpath renders, and the luminance
    response uses Mitsuba's ``stokes``, which computes the same grayscale (test_sensor.py)."""
    import mitsuba as mi
    scalar = mi.variant().startswith("scalar")
    if spec.render.integrator == "tank" and not scalar:
        inner = tank.integrator_dict(spec)
    else:
        inner = {"type": "volpath", "max_depth": spec.render.max_depth}
    if spec.camera.spectral_response == LUMINANCE_RESPONSE and scalar:
        return {"type": "stokes", "integrator": inner}
    return sensor.integrator_dict(inner, *scene_response(spec))


def tank_integrator(spec: SceneSpec, switches: dict) -> dict:
    """``simscatter_tank`` with some of its techniques switched (e.g. ``{"wall_nee": False}``: the
    integrator benchmark), inside the sensor's spectral response."""
    return sensor.integrator_dict(dict(tank.integrator_dict(spec), **switches), *scene_response(spec))


def sampler_spp(sampler: str, spp: int) -> int:
    """The samples per pixel Mitsuba's ``sampler`` takes for a request of ``spp`` (stratified and
    multijitter round to a grid, ldsampler to a power of 4; independent takes any count), asked of
    the sampler itself with its rounding warning silenced (callers say it in one plain line)."""
    import mitsuba as mi
    from . import variant
    variant.setup()
    logger = mi.logger()
    level = logger.log_level()
    logger.set_log_level(mi.LogLevel.Error)
    try:
        return int(mi.load_dict({"type": sampler, "sample_count": int(spp)}).sample_count())
    finally:
        logger.set_log_level(level)


def sensor_dict(spec: SceneSpec, spp: int | None = None, crop: bool = True) -> dict:
    """The scene's camera: a pinhole with a box-filtered film of the frame, cropped to
    ``render.crop_px`` (Mitsuba's film crop: the window's pixels are the frame's) unless ``crop`` is False."""
    import mitsuba as mi
    cam = camera_geometry(spec)
    film = {"type": "hdrfilm", "width": cam.width_px, "height": cam.height_px,
            "rfilter": {"type": "box"}, "pixel_format": "rgb"}
    if crop and spec.crop:
        x, y, w, h = spec.crop
        film.update(crop_offset_x=x, crop_offset_y=y, crop_width=w, crop_height=h)
    return {"type": "perspective", "fov": cam.fov_x_deg, "fov_axis": "x", "near_clip": 1e-3, "far_clip": 1e3,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(cam.origin_m), target=[0, 0, 0], up=list(cam.up)),
            "film": film,
            "sampler": {"type": spec.render.sampler, "sample_count": int(spp or spec.render.spp)}}


def frame_sensor(spec: SceneSpec):
    """The loaded camera of the whole frame (the ground truth of a crop is traced through it, so that
    its rays are the frame's own)."""
    import mitsuba as mi
    register_plugins()
    return mi.load_dict(sensor_dict(spec, spp=1, crop=False))


def scene_dict(spec: SceneSpec, material: MaterialSpec, medium: MediumCoefficients, spp: int | None = None) -> dict:
    """The Mitsuba scene as plain data, without the object (added by :func:`build_scene`)."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    tank = spec.tank
    hi = np.array([tank.inner_width_m, tank.inner_height_m, tank.inner_depth_m]) / 2.0
    ho = hi + tank.wall_thickness_m
    backdrop_z, backdrop_half = backdrop_geometry(spec)
    d = {
        "type": "scene",
        "integrator": _integrator(spec),
        "sensor": sensor_dict(spec, spp),
        "environment": {"type": "constant", "radiance": radiance_dict(spec.lighting.spectrum, spec.lighting.radiance)},
        GLASS_ID: {"type": "cube", "to_world": T().scale(ho.tolist()),
                   "bsdf": {"type": "dielectric", "int_ior": tank.glass_ior, "ext_ior": AIR_IOR}},
        WATER_ID: {"type": "cube", "to_world": T().scale(hi.tolist()),
                   "bsdf": {"type": "dielectric", "int_ior": tank.water_ior, "ext_ior": tank.glass_ior},
                   "interior": {"type": "homogeneous", "scale": 1.0,
                                "sigma_t": _regular(medium.wavelength_nm, medium.sigma_t_per_m),
                                "albedo": _regular(medium.wavelength_nm, medium.albedo),
                                "phase": phase_dict(medium)}},
        BACKDROP_ID: {"type": "rectangle",
                      "to_world": T().translate([0.0, 0.0, backdrop_z]).scale([backdrop_half, backdrop_half, 1.0]),
                      "bsdf": {"type": "pplastic", "diffuse_reflectance": _spectrum(spec.backdrop.reflectance),
                               "alpha": spec.backdrop.roughness, "int_ior": BACKDROP_IOR, "ext_ior": AIR_IOR}},
    }
    lit = spec.lighting
    if lit.ceiling_radiance > 0:  # facing down (-y); null: it emits and neither reflects nor blocks
        d[CEILING_ID] = {"type": "rectangle",
                        "to_world": T().translate([0.0, lit.ceiling_height_m, 0.0]).rotate([1, 0, 0], 90)
                                       .scale(0.5 * lit.ceiling_size_m),
                        "emitter": {"type": "area", "radiance": radiance_dict(lit.spectrum, lit.ceiling_radiance)},
                        "bsdf": {"type": "null"}}
    check_scene_dict(d)
    check_scene_dict({"bsdf": bsdf_dict(material, tank.water_ior)}, "object")
    return d


def polarizer_sheet(z_m: float, theta_deg: float, half_size_m: float) -> dict:
    """A linear ``polarizer`` sheet facing the camera at height z (tests and the naive benchmark).
    Mitsuba's ``theta`` turns clockwise as the camera sees it, so an analyzer for our angle t has
    theta = -t. Keep it small, just covering the field of view: a large sheet would also polarize
    the light that illuminates the object from the front."""
    import mitsuba as mi
    return {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0.0, 0.0, z_m]).scale(half_size_m),
            "bsdf": {"type": "polarizer", "theta": {"type": "spectrum", "value": theta_deg}}}


def register_plugins() -> None:
    """Set the variant up (idempotent) and register simscatter's Mitsuba plugins (phase functions,
    integrators) with it (:mod:`.plugins`)."""
    from . import variant
    from .plugins import register
    variant.setup()
    register()


def build_scene(spec: SceneSpec, material: MaterialSpec, medium: MediumCoefficients,
               object_world: trimesh.Trimesh, spp: int | None = None, extra: dict | None = None,
               vertex_rgb: np.ndarray | None = None, object_emitter: dict | None = None):
    """Build the Mitsuba scene; ``extra`` adds or replaces top-level entries (benchmarks, tests);
    ``vertex_rgb``: the object's per-vertex albedo (replaces the material's uniform one);
    ``object_emitter``: makes the object an emitter too (the oracle's transmission render)."""
    import mitsuba as mi
    register_plugins()
    d = scene_dict(spec, material, medium, spp)
    d[OBJECT_ID] = _mitsuba_mesh(object_world, bsdf_dict(material, spec.tank.water_ior), vertex_rgb, object_emitter)
    if extra:
        d.update(extra)
    # one thread: Mitsuba's parallel loading registers the shapes in a varying order, and their
    # registry ids reach simscatter_tank's kernel as literals (render/tank.py), so a capture could
    # trace every kernel anew
    return mi.load_dict(d, parallel=False)


# ----------------------------------------------------------------------------------------------
# The object-free tank and its parts (validation's scenes, composed in simscatter.simulate.rig)

#: a tiny sphere far below the tank: ground truth traces need a shape called "object"; no effect
DUMMY_OBJECT = {"type": "sphere", "radius": 1e-4, "center": [0.0, -10.0, 0.0]}


def object_free_dict(spec: SceneSpec, medium: MediumCoefficients, spp: int | None = None,
                     lights: bool = True) -> dict:
    """The scene dict of the tank without its object (:data:`DUMMY_OBJECT` instead); ``lights``
    False drops the environment and the ceiling panel."""
    from ..materials import load_material
    d = scene_dict(spec, load_material(spec.object.material), medium, spp=spp)
    if not lights:
        d.pop("environment", None)
        d.pop(CEILING_ID, None)
    d[OBJECT_ID] = dict(DUMMY_OBJECT)
    return d


def absorbing_water(d: dict, wavelength_nm=None, sigma_t_per_m=None) -> None:
    """Make the scene dict's water absorb only (albedo 0), optionally with its own spectral
    ``sigma_t_per_m`` on ``wavelength_nm`` (all zero: clear)."""
    interior = d[WATER_ID]["interior"]
    if sigma_t_per_m is not None:
        sig = np.asarray(sigma_t_per_m, float)
        interior["sigma_t"] = _regular(wavelength_nm, sig) if np.any(sig > 0) else _spectrum(0.0)
    interior["albedo"] = _spectrum(0.0)
    interior["phase"] = {"type": "isotropic"}


def scattering_water(d: dict, sigma_t_per_m: float) -> None:
    """Make the scene dict's water scatter without absorbing: albedo 1, a spectrally flat sigma_t [1/m]
    (its phase function kept)."""
    interior = d[WATER_ID]["interior"]
    interior["sigma_t"] = _spectrum(sigma_t_per_m)
    interior["albedo"] = _spectrum(1.0)


def point_light_dict(position_m, intensity_w_per_sr: float) -> dict:
    """An isotropic point light, spectrally flat radiant intensity [W/sr]."""
    return {"type": "point", "position": [float(v) for v in position_m],
            "intensity": {"type": "spectrum", "value": float(intensity_w_per_sr)}}


def emitting_rectangle(z_m: float, half_size_m, radiance: float) -> dict:
    """A flat emitter facing +z (the camera) at height z, half sizes (x, y, 1) [m]."""
    import mitsuba as mi
    return {"type": "rectangle", "to_world": mi.ScalarTransform4f().translate([0.0, 0.0, z_m]).scale(list(half_size_m)),
            "emitter": {"type": "area", "radiance": {"type": "spectrum", "value": float(radiance)}}}


def orthographic_sensor(z_m: float, half_m: float, n_px: int, spp: int) -> dict:
    """An orthographic camera at height z looking along -z over a (2 half)^2 square, n_px^2 pixels."""
    import mitsuba as mi
    T = mi.ScalarTransform4f
    return {"type": "orthographic", "near_clip": 1e-4, "far_clip": 10.0,
            "to_world": T().look_at(origin=[0.0, 0.0, z_m], target=[0.0, 0.0, -1.0],
                                    up=[0.0, 1.0, 0.0]) @ T().scale([half_m, half_m, 1.0]),
            "film": {"type": "hdrfilm", "width": int(n_px), "height": int(n_px), "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": "independent", "sample_count": int(spp)}}


def single_scatter_integrator(spec: SceneSpec, mode: str, backdrop_radiance=None) -> dict:
    """``simscatter_single`` (exactly one scattering event, :mod:`.single`) inside the sensor's
    spectral response; ``mode`` "rig" (the rig's lights, the backdrop from its table) or "point"."""
    from . import single
    _, half = backdrop_geometry(spec)
    return sensor.integrator_dict(single.integrator_dict(mode, backdrop_radiance, half), *scene_response(spec))


def load(d: dict):
    """Load a scene dict built here (plugins registered first)."""
    import mitsuba as mi
    register_plugins()
    return mi.load_dict(d, parallel=False)   # a fixed registration order (build_scene)
