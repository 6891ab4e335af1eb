"""One shot: spec, material, view and dose, and everything rendered of it.

A :class:`Shot` composes, once, what every render of that view sees: the medium at the dose and in
clean water, the object placed in the tank (mesh, albedo, pose), the output images' camera and the
spec Mitsuba renders at. It builds every scene a capture, the oracle's truth and the separation need
(:meth:`Shot.scene`: turbid or clean water, the material, a perfect absorber, an emitting object,
the lights on or off), renders Stokes on them and traces the ground truth. The Mitsuba side is
:mod:`simscatter.render`; nothing above this layer builds a scene itself.
"""
from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass

import numpy as np
import trimesh

from .. import camera, texture
from ..config import SceneSpec, SpecError
from ..camera import CameraGeometry, camera_geometry
from ..geometry import place_object
from ..materials import MaterialSpec
from ..medium import MediumCoefficients, coefficients
from ..shapes import VIEWS, normalise, object_rotation, resolve, vertex_albedo
from ..spectra import LUMINANCE

#: the context [px] a denoised crop renders on each side of its window and cuts after the denoiser:
#: without it OIDN sees the crop's edge, and the outer 2 px of a 256 px crop differed by 2.6% RMS
#: (2-8 px: 1.4%) from the same pixels denoised with 32 px of context; with 8 px, 0.8% (0.6%)
#: (16 spp, 30 ml, the vase's silhouette; docs/experiments.md); it costs 13% more pixels at 256 px
DENOISE_MARGIN_PX = 8

#: the object's light in the oracle's transmission renders: a uniform Lambertian emitter
UNIT_GLOW = {"type": "area", "radiance": {"type": "spectrum", "value": 1.0}}


@dataclass(frozen=True)
class ObjectInTank:
    label: str                   # from the mesh's file name or the built-in's name
    mesh: trimesh.Trimesh        # normalised (and subdivided when textured), object frame [m]
    vertex_rgb: np.ndarray | None  # (V, 3) linear albedo per vertex, or None: the material's
    rotation: np.ndarray         # (3, 3) pose then view, about the tank centre
    world: trimesh.Trimesh       # the mesh placed in the tank (world frame) [m]
    albedo: str                  # where the albedo comes from (sidecar)


def object_in_tank(spec: SceneSpec, material: MaterialSpec, view: str) -> ObjectInTank:
    """The scene's object as every render of this view sees it: the mesh normalised to
    ``object.size_m``, its albedo (mesh colours, plus the procedural texture: a subdivided mesh with
    a grey albedo per vertex), turned by its pose and the view, moved by ``object.offset_m``.
    Made once for the last few (object, view) of this process: a capture's shots share it (read only)."""
    key = json.dumps([dataclasses.asdict(spec.object), spec.source, material.diffuse_albedo, view], sort_keys=True)
    if key not in _PLACED:
        while len(_PLACED) >= 4:
            _PLACED.pop(next(iter(_PLACED)))
        _PLACED[key] = _object_in_tank(spec, material, view)
    return _PLACED[key]


_PLACED: dict[str, ObjectInTank] = {}


def _object_in_tank(spec: SceneSpec, material: MaterialSpec, view: str) -> ObjectInTank:
    mesh, source_label = resolve(spec.object.shape, spec.source)
    mesh_n = normalise(mesh, spec.object.size_m)
    vertex_rgb = vertex_albedo(mesh_n) if spec.object.albedo == "mesh" else None
    albedo = "mesh colours (luminance of linear sRGB)" if vertex_rgb is not None else "material"
    if spec.object.texture != "none":  # base + procedural noise
        albedo = f"{albedo} + procedural texture '{spec.object.texture}' (texture.py)"
        base = vertex_rgb @ LUMINANCE if vertex_rgb is not None else material.diffuse_albedo
        mesh_n, grey = texture.textured(mesh_n, base, spec.object.texture, spec.object.texture_seed)
        vertex_rgb = np.repeat(grey[:, None], 3, axis=1)
    rot = object_rotation(view, spec.object.yaw_deg, spec.object.tilt_deg)
    return ObjectInTank(source_label, mesh_n, vertex_rgb, rot, place_object(mesh_n, rot, spec.object.offset_m), albedo)


def rendered_spec(spec: SceneSpec) -> SceneSpec:
    """The spec Mitsuba renders: at sensor resolution (one Stokes value per sensor pixel) when the
    camera's mosaic is on, else the output images' size."""
    if spec.camera.mosaic == "off":
        return spec
    return spec.with_overrides({"render.width_px": 2 * spec.width_px, "render.height_px": 2 * spec.height_px,
                                "render.crop_px": [2 * int(v) for v in spec.render.crop_px]})


def absorber(material: MaterialSpec) -> MaterialSpec:
    """The material made a perfect absorber (reflects nothing, still polarization aware)."""
    return dataclasses.replace(material, diffuse_albedo=0.0, specular_weight=0.0)


@dataclass(frozen=True, eq=False)
class Shot:
    """spec + material + view + dose: the one value every render of a sample is made from."""
    spec: SceneSpec
    material: MaterialSpec
    view: str = "front"
    dose_ml: float = 0.0

    def __post_init__(self):
        if self.view not in VIEWS:
            raise SpecError(f"unknown view '{self.view}' (views: {', '.join(VIEWS)})")

    @functools.cached_property
    def medium(self) -> MediumCoefficients:
        """The water at the shot's dose."""
        return coefficients(self.spec, self.dose_ml)

    @functools.cached_property
    def clean_medium(self) -> MediumCoefficients:
        """The same tank in clean water (0 ml)."""
        return coefficients(self.spec, 0.0)

    @functools.cached_property
    def placed(self) -> ObjectInTank:
        return object_in_tank(self.spec, self.material, self.view)

    @functools.cached_property
    def camera(self) -> CameraGeometry:
        """The output images' camera (the ground truth's pixels)."""
        return camera_geometry(self.spec)

    @functools.cached_property
    def margin_px(self) -> tuple[int, int, int, int]:
        """(left, top, right, bottom) [output px] rendered around a crop for the denoiser's context
        and cut after it (:meth:`denoise`): ``DENOISE_MARGIN_PX``, within the frame; none without a
        crop or a denoiser."""
        c = self.spec.crop
        if c is None or self.spec.render.denoise == "off":
            return (0, 0, 0, 0)
        x, y, w, h = c
        m = DENOISE_MARGIN_PX
        return (min(m, x), min(m, y), min(m, self.spec.width_px - x - w), min(m, self.spec.height_px - y - h))

    @functools.cached_property
    def render_spec(self) -> SceneSpec:
        """The spec Mitsuba renders: :func:`rendered_spec` of the shot's, its crop widened by :attr:`margin_px`."""
        if not any(self.margin_px):
            return rendered_spec(self.spec)
        l, t, r, b = self.margin_px
        x, y, w, h = self.spec.crop
        return rendered_spec(self.spec.with_overrides({"render.crop_px": [x - l, y - t, w + l + r, h + t + b]}))

    def trim(self, image: np.ndarray) -> np.ndarray:
        """A render of this shot (..., rows, columns, channels) without its denoiser margin."""
        if not any(self.margin_px):
            return image
        k = 1 if self.spec.camera.mosaic == "off" else 2   # render px per output px
        l, t, r, b = (k * v for v in self.margin_px)
        rows, cols = image.shape[-3], image.shape[-2]
        return image[..., t:rows - b, l:cols - r, :]

    def render_as_sample(self, scene, seed: int) -> np.ndarray:
        """A derived image's Stokes render (truth maps, separated images) as the sample's own was
        made: the same seed, the scene's sample count (build it at the sample's spp), the sample's
        denoiser, the crop's margin cut (:meth:`denoise`); the sidecar's ``rendered_as`` says so."""
        return self.denoise(self.render(scene, seed, self.sample_count(scene)))

    def denoise(self, stokes: np.ndarray) -> np.ndarray:
        """A render of this shot through the scene's denoiser (``render.denoise``), margin cut: the
        window's Stokes image as a capture keeps it."""
        from ..denoise import denoise_as
        return self.trim(denoise_as(stokes, self.spec.render) if self.spec.render.denoise != "off" else stokes)

    def scene(self, *, clean: bool = False, material: MaterialSpec | None = None, albedo: bool = True,
              emitter: dict | None = None, lights: bool = True, spp: int | None = None, extra: dict | None = None):
        """The loaded Mitsuba scene of this shot at :attr:`render_spec`'s size.

        ``clean``: clear water instead of the dose; ``material``: instead of the shot's (e.g.
        :func:`absorber`); ``albedo``: the object's per-vertex albedo (mesh colours, texture), else
        the material's uniform one; ``emitter``: the object emits too (e.g. :data:`UNIT_GLOW`);
        ``lights``: False turns the environment and the ceiling panel off; ``extra``: top-level
        entries added or replaced (benchmarks)."""
        from ..render.scene import build_scene
        spec = self.render_spec
        if not lights:
            spec = spec.with_overrides({"lighting.radiance": 0.0, "lighting.ceiling_radiance": 0.0})
        return build_scene(spec, material or self.material, self.clean_medium if clean else self.medium,
                          self.placed.world, spp=spp, extra=extra,
                          vertex_rgb=self.placed.vertex_rgb if albedo else None, object_emitter=emitter)

    def series_scene(self, doses_ml, *, spp: int | None = None, extra: dict | None = None,
                     mixture: str | None = None):
        """One scene that renders every dose of ``doses_ml`` [ml] from one set of paths
        (``simscatter_tank``'s dose series; :meth:`render_series` gives one Stokes image per dose).
        The doses must share the phase matrix (:func:`simscatter.medium.phase_groups`) and hold
        at least one turbid dose, whose medium gives the scene its phase function. ``mixture``:
        the hero-dose mixture (:data:`simscatter.render.tank.DOSE_MIXTURES`; None: the scene's,
        :func:`simscatter.render.tank.dose_mixture`)."""
        from ..medium import phase_groups
        from ..render.scene import build_scene, tank_integrator
        from ..render.tank import dose_mixture, dose_props
        doses = [float(d) for d in doses_ml]
        groups = phase_groups(self.spec, doses)
        if len(groups) != 1:
            raise SpecError(f"doses {doses} ml scatter with {len(groups)} different phase matrices "
                            "(none turbid, or the stock's host index changes with the dose): render them in separate passes")
        mediums = [coefficients(self.spec, d) for d in doses]
        phase_medium = next(m for m in mediums if m.dose_ml > 0)
        spec = self.render_spec
        return build_scene(spec, self.material, phase_medium, self.placed.world, spp=spp,
                           extra=dict(extra or {}, integrator=tank_integrator(spec, dict(
                               dose_props(mediums), dose_mixture=mixture or dose_mixture(self.spec)))),
                           vertex_rgb=self.placed.vertex_rgb)

    @staticmethod
    def render_series(scene, seed: int, spp: int | None = None) -> np.ndarray:
        """(doses, h, w, 4) grayscale Stokes S0..S3 of a :meth:`series_scene`, one image per dose."""
        from ..render.stokes import render_dose_series
        return render_dose_series(scene, seed, spp)

    @staticmethod
    def sample_count(scene) -> int:
        """The samples per pixel the scene's sampler takes (stratified rounds to a square)."""
        from ..render.stokes import sample_count
        return sample_count(scene)

    @staticmethod
    def render(scene, seed: int, spp: int | None = None) -> np.ndarray:
        """(h, w, 4) grayscale Stokes S0..S3 of ``scene`` (``spp``: the scene's sampler count)."""
        from ..render.stokes import render_stokes
        return render_stokes(scene, seed, spp)

    def trace(self, scene):
        """The ground truth of ``scene`` at the output images' size (the crop's pixels only when
        ``render.crop_px`` sets one, traced with the whole frame's rays), through the tank walls."""
        from ..render.groundtruth import trace
        if self.spec.crop is None:
            return trace(scene, self.camera, self.spec.tank.glass_ior, self.spec.tank.water_ior)
        from ..render.scene import frame_sensor
        return trace(scene, self.camera, self.spec.tank.glass_ior, self.spec.tank.water_ior,
                     window=self.spec.crop, sensor=frame_sensor(self.spec))

    def object_mask_at(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """Whether the rays through frame positions (px, py) [px of the output frame] see the object
        through the walls (bool per position), on a light scene of this shot (clear water, no lights)."""
        from ..render.groundtruth import trace_mask
        scene, sensor = self._mask_scene
        return trace_mask(scene, self.camera, self.spec.tank.glass_ior, self.spec.tank.water_ior, px, py,
                          sensor=sensor)

    @functools.cached_property
    def _mask_scene(self):
        """(scene, the frame's camera) that :meth:`object_mask_at` traces: the capture's own mesh."""
        from ..render.scene import frame_sensor
        return self.scene(clean=True, albedo=False, lights=False, spp=1), frame_sensor(self.spec)
