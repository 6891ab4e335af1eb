"""One capture, end to end: spec + mesh + view + dose -> images, clean reference, ground truth.

:func:`capture` runs named stages on one :class:`simscatter.simulate.Shot` (in the manner of
pvlib's ModelChain): render the clean reference, render the sample, trace the ground truth, measure
the texture, set the exposure, develop the images through the camera model, write the sidecar
(:mod:`simscatter.writers.sidecar`). The clean (0 ml) reference renders the same scene with clear
water and the same seed; the ground truth (identical for both) is traced once.
"""
from __future__ import annotations

import hashlib
import re
import time
from dataclasses import dataclass, field

import numpy as np

from . import camera, texture
from .config import SceneSpec, SpecError
from .denoise import denoise_stokes, sidecar_entry as denoise_entry
from .materials import MaterialSpec
from .medium import MediumCoefficients
from .simulate import (  # noqa: F401 (ObjectInTank, object_in_tank, rendered_spec: re-exported)
    GroundTruth,
    ObjectInTank,
    Shot,
    backend,
    develop,
    object_in_tank,
    rendered_spec,
    scene_response,
)
from .simulate.shot import LUMINANCE
from .writers import sidecar
from .writers.sidecar import CONVENTIONS  # noqa: F401 (re-exported: the sidecar's conventions text)


@dataclass
class Capture:
    name: str                    # <Object>_<view>_<k>
    images: np.ndarray           # (H, W, 4) float32 I0, I45, I90, I135 in [0, 1]
    clean_images: np.ndarray     # (H, W, 4) float32, the same view in clean water (0 ml)
    ground_truth: GroundTruth
    metadata: dict               # everything needed to reproduce the sample (sidecar)
    timings_s: dict = field(default_factory=dict)  # not stored: it would break byte-identical output
    raw: np.ndarray | None = None  # (2H, 2W) float32 raw mosaic in [0, 1] when camera.mosaic is on
    stokes: np.ndarray | None = None  # (h, w, 4) S0..S3 radiance before the sensor model, at the render's size
    separation: dict | None = None   # renderer-separated diffuse/specular images (simscatter/separation.py)


def object_name(label: str) -> str:
    """A dataset object name: CamelCase letters and digits, no underscores (names split on '_')."""
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", label) if p]
    name = "".join(p[:1].upper() + p[1:] for p in parts)
    if not name:
        raise SpecError(f"cannot make an object name from '{label}'")
    return name


def spectrum_effect(spec: SceneSpec, coeffs: MediumCoefficients) -> dict:
    """What ``lighting.spectrum`` does for this camera and medium: a grey surface's brightness
    relative to flat light of the same 560 nm radiance, and the medium's extinction averaged over
    the wavelengths with the camera response alone (flat light) and with response x illuminant."""
    from .spectra import NORMALISED_AT_NM, relative_power, weighted_ratio
    name = spec.lighting.spectrum
    rwl, r = scene_response(spec)
    wl = np.asarray(coeffs.wavelength_nm, float)
    rw = np.interp(wl, rwl, r, left=0.0, right=0.0)
    e = relative_power(name, wl)
    sig = np.asarray(coeffs.sigma_t_per_m, float)
    return {"name": name, "source": "flat" if name == "flat" else "colour-science SDS_ILLUMINANTS",
            "normalised_at_nm": NORMALISED_AT_NM,
            "grey_card_ratio": weighted_ratio(name, rwl, r),
            "sigma_t_per_m_response_weighted_flat": float(np.sum(rw * sig) / np.sum(rw)),
            "sigma_t_per_m_response_weighted_lit": float(np.sum(rw * e * sig) / np.sum(rw * e))}


def _no_note(*args, **kwargs) -> None:
    pass


def mesh_sha256(mesh) -> str:
    """sha256 of the normalised mesh's vertices (float64) and faces (int64)."""
    return hashlib.sha256(np.ascontiguousarray(mesh.vertices, np.float64).tobytes()
                          + np.ascontiguousarray(mesh.faces, np.int64).tobytes()).hexdigest()


def render_clean(shot: Shot, seed: int, spp: int) -> np.ndarray:
    """Stage: the clean-water Stokes render. First, in a process without the turbid scene: Dr.Jit
    traces every live phase function instance into a kernel's dispatch, so a live Mie plugin slows
    other renders."""
    scene = shot.scene(clean=True, spp=spp)
    stokes = shot.render(scene, seed, shot.sample_count(scene))
    del scene
    return stokes


def measure_texture(shot: Shot, gt: GroundTruth) -> dict:
    """Stage: the LBP statistic of the object's imaged albedo (the sidecar's ``texture``)."""
    placed = shot.placed
    albedo_v = placed.vertex_rgb @ LUMINANCE if placed.vertex_rgb is not None \
        else np.full(len(placed.world.vertices), shot.material.diffuse_albedo)
    try:
        lbp = texture.lbp_mean(texture.imaged_albedo(placed.world, albedo_v, gt.point_m, gt.face_index), gt.mask)
    except ValueError:  # no pixel inside the eroded mask (object too small or out of view)
        lbp = None
    return sidecar.texture_entry(shot.spec, lbp)


def exposure_gain(spec: SceneSpec, stokes: np.ndarray, clean_stokes: np.ndarray | None,
                  reference: Capture | None) -> float:
    """Stage: the gain per unit radiance. Fixed, or the clean capture's (auto exposure: set once in
    clean water and kept while the emulsion goes in)."""
    if reference is not None:
        return reference.metadata["sensor"]["gain_per_radiance"]
    if spec.camera.exposure != "auto":
        return spec.camera.exposure_gain
    ref = clean_stokes if clean_stokes is not None else stokes
    try:
        return camera.auto_gain(camera.analyzer_images(ref, spec.camera.extinction_ratio))
    except ValueError as exc:
        raise SpecError(f"camera.exposure = auto: {exc}") from None


def capture(spec: SceneSpec, material: MaterialSpec, view: str, dose_ml: float, *,
            k: int, seed: int, label: str | None = None, spp: int | None = None,
            clean_reference: bool = True, reference: Capture | None = None,
            progress=None) -> tuple[Capture, Capture | None]:
    """Render one sample and its clean reference. Returns (sample, clean) where ``clean`` is None
    when the dose itself is 0 (the sample is its own clean reference) or ``clean_reference`` is False
    (then the sample's CleanWater holds its own images: benchmarks only).

    ``reference``: the clean (k = 0) capture of the same spec, material and view from an earlier
    call (sweeps: one per object and view). Its images (CleanWater), ground truth and exposure gain
    are reused instead of rendering the clean scene and tracing the ground truth again; ``clean``
    is then None. With the same seed the bytes equal those of a call without it.

    ``seed``: the render seed of both renders; the sensor noise is seeded from (seed, k, 1).
    ``progress``: a :class:`simscatter.progress.Progress` told when each stage starts (stderr only)."""
    t = {}
    t0 = time.perf_counter()
    info = backend()
    shot = Shot(spec, material, view, dose_ml)  # refuses an unknown view
    if reference is not None and (reference.metadata.get("view") != view or reference.metadata.get("dose_index") != 0):
        raise ValueError(f"reference {reference.name} is not the clean (k = 0) capture of view '{view}'")
    placed = shot.placed
    obj = object_name(label or placed.label)
    turbid, clean = shot.medium, shot.clean_medium
    spp = spp or spec.render.spp
    render_spec = shot.render_spec
    t["scene_build"] = time.perf_counter() - t0

    note = progress.note if progress is not None else _no_note
    size = f"{render_spec.width_px}x{render_spec.height_px} px, {spp} spp"
    clean_stokes = None
    t0 = time.perf_counter()
    if dose_ml > 0 and clean_reference and reference is None:
        note(f"rendering the clean-water reference ({size})")
        clean_stokes = render_clean(shot, seed, spp)
    t["clean_render"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    scene = shot.scene(spp=spp)
    eff_spp = shot.sample_count(scene)
    t["scene_build"] += time.perf_counter() - t0
    # turbid vs clean render: 9.2 s vs 3.3 s at 30 ml (BENCHMARKS.md, phase function cost), so ~3x
    note(f"rendering the {dose_ml:g} ml sample ({size})",
         eta_s=3.0 * t["clean_render"] if t["clean_render"] > 0 else None)
    t0 = time.perf_counter()
    stokes = shot.render(scene, seed, eff_spp)
    t["stokes_render"] = time.perf_counter() - t0

    note(f"sample rendered in {t['stokes_render']:.1f} s; tracing the ground truth" if reference is None
         else f"sample rendered in {t['stokes_render']:.1f} s")
    t0 = time.perf_counter()
    gt = reference.ground_truth if reference is not None else shot.trace(scene)
    t["ground_truth"] = time.perf_counter() - t0
    texture_meta = measure_texture(shot, gt)
    if spec.render.denoise != "off":
        note(f"denoising ({spec.render.denoise})")
        t0 = time.perf_counter()
        stokes = denoise_stokes(stokes, spec.render.denoise)
        if clean_stokes is not None:
            clean_stokes = denoise_stokes(clean_stokes, spec.render.denoise)
        t["denoise"] = time.perf_counter() - t0

    gain = exposure_gain(spec, stokes, clean_stokes, reference)
    images, raw = develop(spec, stokes, gain, [seed, k, 1])
    if reference is not None:
        clean_images, clean_raw = reference.images, reference.raw
    else:
        clean_images, clean_raw = develop(spec, clean_stokes, gain, [seed, 0, 1]) if clean_stokes is not None \
            else (images, raw)

    sensor = sidecar.sensor_entry(spec, gain, (render_spec.width_px, render_spec.height_px),
                                  camera.MOSAIC_ANGLES_DEG if raw is not None else None)
    common = dict(obj=obj, shot=shot, placed=placed, seed=seed, spp=eff_spp, variant=info.variant,
                  camera=shot.camera.to_dict(), sensor=sensor, mesh_sha256=mesh_sha256(placed.mesh),
                  texture=texture_meta, mask_fraction=float(gt.mask.mean()), versions=sidecar.versions(info),
                  denoise=denoise_entry(spec.render.denoise))

    def meta(name: str, coeffs: MediumCoefficients, kk: int, imgs: np.ndarray) -> dict:
        return sidecar.sample_sidecar(name=name, kk=kk, coeffs=coeffs, images=imgs,
                                      lighting_spectrum=spectrum_effect(spec, coeffs), **common)

    name = f"{obj}_{view}_{k}"
    sample = Capture(name, images, clean_images, gt, meta(name, turbid, k, images), t, raw, stokes.astype(np.float32))
    ref = None
    if clean_stokes is not None:
        name0 = f"{obj}_{view}_0"
        ref = Capture(name0, clean_images, clean_images, gt, meta(name0, clean, 0, clean_images), t, clean_raw,
                      clean_stokes.astype(np.float32))
    return sample, ref
