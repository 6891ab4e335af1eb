"""One capture, end to end: spec + mesh + view + dose -> images, clean reference, ground truth.

:func:`capture` runs named stages on one :class:`simscatter.simulate.Shot` (in the manner of
pvlib's ModelChain): render the clean reference, render the sample, trace the ground truth, measure
the texture, set the exposure, develop the images through the camera model, write the sidecar
(:mod:`simscatter.writers.sidecar`). The clean (0 ml) reference renders the same scene with clear
water and the same seed; the ground truth (identical for both) is traced once.
"""
from __future__ import annotations

import contextlib
import hashlib
import re
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Iterator

import numpy as np

from . import camera, texture
from .config import SceneSpec, SpecError
from .denoise import sidecar_entry as denoise_entry
from .materials import MaterialSpec
from .quality import preset_entry as quality_entry
from .medium import MediumCoefficients
from .camera import develop, scene_response, sensor_entry
from .simulate import GroundTruth, Shot, backend, rendered_spec
from .spectra import LUMINANCE
from .writers import sidecar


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


@contextlib.contextmanager
def _timed(timings_s: dict, key: str):
    """Add the wall time [s] of the block to ``timings_s[key]`` (a capture's ``timings_s``)."""
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings_s[key] = timings_s.get(key, 0.0) + time.perf_counter() - t0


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


def frame_clean_stokes(shot: Shot, seed: int, spp: int) -> np.ndarray:
    """The whole frame's clean render of a cropped shot, denoised as the capture is: what sets the
    frame's auto exposure (a crop's gain is the frame's, never the window's own)."""
    frame = Shot(shot.spec.with_overrides({"render.crop_px": [0, 0, 0, 0]}), shot.material, shot.view, shot.dose_ml)
    return frame.denoise(render_clean(frame, seed, spp))


def exposure_gain(spec: SceneSpec, stokes: np.ndarray, clean_stokes: np.ndarray | None,
                  clean: Capture | None, frame_clean=None) -> float:
    """Stage: the gain per unit radiance. Fixed, or the clean capture's (auto exposure: set once in
    clean water and kept while the emulsion goes in); for a crop, that of the whole frame's clean
    capture (``frame_clean()`` renders it)."""
    if clean is not None:
        return clean.metadata["sensor"]["gain_per_radiance"]
    if spec.camera.exposure != "auto":
        return spec.camera.exposure_gain
    ref = clean_stokes if clean_stokes is not None else stokes
    if spec.crop is not None:
        ref = frame_clean()
    try:
        return camera.auto_gain(camera.micropolarizer_images(ref, spec.camera.extinction_ratio))
    except ValueError as exc:
        raise SpecError(f"camera.exposure = auto: {exc}") from None


def develop_images(spec: SceneSpec, stokes: np.ndarray, clean_stokes: np.ndarray | None, gain: float,
                   seed: int, k: int, clean: Capture | None):
    """Stage: the camera model on the sample's and the clean render (noise seeded from (seed, k, 1) and
    (seed, 0, 1)): (images, raw, clean_images, clean_raw). Without a clean render the sample is its
    own reference, or the clean capture's images are reused."""
    images, raw = develop(spec, stokes, gain, [seed, k, 1])
    if clean is not None:
        return images, raw, clean.images, clean.raw
    if clean_stokes is None:
        return images, raw, images, raw
    return (images, raw) + tuple(develop(spec, clean_stokes, gain, [seed, 0, 1]))


def capture(spec: SceneSpec, material: MaterialSpec, view: str, dose_ml: float, *,
            k: int, seed: int, label: str | None = None, spp: int | None = None,
            with_clean: bool = True, clean: Capture | None = None,
            progress=None, crop_placement: dict | None = None) -> tuple[Capture, Capture | None]:
    """Render one sample and its clean reference. Returns (sample, clean capture) where the clean
    capture is None when the dose itself is 0 (the sample is its own clean reference), when ``clean``
    is given, or when ``with_clean`` is False (then the sample's CleanWater holds its own images:
    benchmarks only).

    ``clean``: the clean (k = 0) capture of the same spec, material and view from an earlier call
    (sweeps: one per object and view). Its images (CleanWater), ground truth and exposure gain are
    reused instead of rendering the clean scene and tracing the ground truth again. With the same
    seed the bytes equal those of a call without it.

    ``seed``: the render seed of both renders; the sensor noise is seeded from (seed, k, 1).
    ``progress``: a :class:`simscatter.progress.Progress` told when each stage starts (stderr only)."""
    samples, ref = capture_series(spec, material, view, [dose_ml], ks=[k], seed=seed, label=label, spp=spp,
                                  with_clean=with_clean, clean=clean, progress=progress,
                                  crop_placement=crop_placement)
    return samples[0], ref


def passes(spec: SceneSpec, doses_ml, per_pass: int = 0) -> list[list[float]]:
    """The turbid doses of a series split into the passes that render them: doses sharing one phase
    matrix (:func:`simscatter.medium.phase_groups`) go together, at most ``per_pass`` at a time
    (0: no limit, 1: every dose its own render). Depends only on the list, never on what is done."""
    from .medium import phase_groups
    if per_pass < 0:
        raise SpecError(f"doses per pass = {per_pass} must be >= 0 (0: all that share a phase matrix)")
    out = []
    for group in phase_groups(spec, doses_ml):
        step = per_pass or len(group)
        out += [group[i: i + step] for i in range(0, len(group), step)]
    return out


#: the sidecar's words on a shared pass (``series_pass``)
SERIES_NOTE = ("these doses were rendered from one set of paths (simscatter_tank's dose series: each path "
               "samples its free flights for one hero dose and every dose is weighted by the balance "
               "heuristic over (wavelength, dose)); each dose is unbiased, but their render noise is "
               "correlated: differences between doses are less noisy than each image")


def capture_series(spec: SceneSpec, material: MaterialSpec, view: str, doses_ml, *,
                   ks, seed: int, label: str | None = None, spp: int | None = None,
                   with_clean: bool = True, clean: Capture | None = None,
                   progress=None, crop_placement: dict | None = None) -> tuple[list[Capture], Capture | None]:
    """Render the samples of several doses [ml] (named by ``ks``) of one object-view from ONE set of
    paths, and their clean reference: (samples in the order of ``doses_ml``, clean or None, as
    :func:`capture`). Several doses must share a phase matrix (:func:`passes`) and be turbid, and
    their sidecars say so (``series_pass``). ``crop_placement``: how the spec's crop
    (``render.crop_px``) was placed (the sidecar's ``crop``)."""
    st = _Series(spec, material, view, doses_ml, ks, seed, spp, label, with_clean, clean, progress)
    samples = list(st.run(crop_placement))
    return samples, st.clean_capture


def series_samples(spec: SceneSpec, material: MaterialSpec, view: str, doses_ml, *, ks, seed: int,
                   label: str | None, clean: Capture, progress=None,
                   crop_placement: dict | None = None) -> Iterator[Capture]:
    """:func:`capture_series` with the clean capture given, its samples yielded one by one as each
    is finished (denoised, exposed, developed): a caller writes one while the next is made (and
    the one after it is denoised). The bytes are those of :func:`capture_series`."""
    yield from _Series(spec, material, view, doses_ml, ks, seed, None, label, True, clean, progress).run(crop_placement)


class _Series:
    """The stages of :func:`capture_series`, in their order; each fills what the next one reads."""

    def __init__(self, spec, material, view, doses_ml, ks, seed, spp, label, with_clean, clean, progress):
        self.doses = [float(d) for d in doses_ml]
        self.ks = [int(k) for k in ks]
        if not self.doses or len(self.ks) != len(self.doses):
            raise ValueError("capture_series needs one k per dose")
        self.multi = len(self.doses) > 1
        if self.multi and min(self.doses) <= 0:
            raise SpecError("a shared pass holds turbid doses only (clean water renders on its own)")
        self.spec, self.material, self.view, self.seed, self.spp, self.label = spec, material, view, seed, spp, label
        self.with_clean, self.clean = with_clean, clean
        self.note = progress.note if progress is not None else _no_note
        self.t = dict.fromkeys(("scene_build", "clean_render", "stokes_render", "ground_truth"), 0.0)
        self.clean_stokes = None
        self.clean_capture = None

    def build(self) -> None:
        spec, view, clean = self.spec, self.view, self.clean
        with _timed(self.t, "scene_build"):
            self.info = backend()
            self.shot = Shot(spec, self.material, view, self.doses[0])  # refuses an unknown view
            if clean is not None and (clean.metadata.get("view") != view or clean.metadata.get("dose_index") != 0):
                raise ValueError(f"{clean.name} is not the clean (k = 0) capture of view '{view}'")
            self.obj = object_name(self.label or self.shot.placed.label)
            self.mediums = [self.shot.medium] + [Shot(spec, self.material, view, d).medium for d in self.doses[1:]]
            self.spp = self.spp or spec.render.spp
            self.render_spec = rendered_spec(spec)   # the window's render size (a denoiser margin aside)
        self.size = "{}x{} px, {} spp".format(*self.render_spec.image_size_px, self.spp)

    def render_clean(self) -> None:
        if self.doses[0] > 0 and self.with_clean and self.clean is None:
            self.note(f"rendering the clean-water reference ({self.size})")
            with _timed(self.t, "clean_render"):
                self.clean_stokes = render_clean(self.shot, self.seed, self.spp)

    def render_doses(self) -> None:
        shot, t = self.shot, self.t
        with _timed(t, "scene_build"):
            self.scene = shot.series_scene(self.doses, spp=self.spp) if self.multi else shot.scene(spp=self.spp)
            self.eff_spp = shot.sample_count(self.scene)
        what = (f"the {', '.join(f'{d:g}' for d in self.doses)} ml samples in one pass" if self.multi
                else f"the {self.doses[0]:g} ml sample")
        # turbid vs clean render: 9.2 s vs 3.3 s at 30 ml (BENCHMARKS.md, phase function cost), so ~3x;
        # the clean render is this series' own or the given clean capture's
        ct = self.clean.timings_s if self.clean is not None else {}
        clean_s = t["clean_render"] or ct.get("clean_render") or ct.get("stokes_render", 0.0)
        self.note(f"rendering {what} ({self.size})", eta_s=3.0 * clean_s if clean_s > 0 else None)
        with _timed(t, "stokes_render"):
            self.stokes = (shot.render_series(self.scene, self.seed, self.eff_spp) if self.multi
                           else shot.render(self.scene, self.seed, self.eff_spp)[None])

    def trace(self) -> None:
        self.note(f"rendered in {self.t['stokes_render']:.1f} s" + ("; tracing the ground truth" if self.clean is None else ""))
        with _timed(self.t, "ground_truth"):
            self.gt = self.clean.ground_truth if self.clean is not None else self.shot.trace(self.scene)
        del self.scene
        self.texture = measure_texture(self.shot, self.gt)

    def run(self, crop_placement) -> Iterator[Capture]:
        """The stages in order; the samples are yielded as :meth:`finish` makes them."""
        self.build()            # the shot, the doses' media, the names
        self.render_clean()     # clean water, first: a live Mie phase function would slow it
        self.render_doses()     # every dose from one set of paths
        self.trace()            # the ground truth (or the clean capture's)
        self.note(f"denoising ({self.spec.render.denoise})" if self.spec.render.denoise != "off" else "developing")
        denoise = self.denoiser()
        # Each dose's denoiser call runs on a thread while the sample before it is developed and
        # written (OIDN leaves the GIL): the same calls on the same images, so the same bytes.
        # "denoise" times what the samples wait for it.
        with ThreadPoolExecutor(1, thread_name_prefix="simscatter-denoise") as pool:
            ahead = pool.submit(denoise, self.stokes[0])
            for i in range(len(self.doses)):
                with _timed(self.t, "denoise"):
                    stokes = ahead.result()
                if i + 1 < len(self.doses):
                    ahead = pool.submit(denoise, self.stokes[i + 1])
                yield self.finish(i, crop_placement, stokes)   # gain (first dose), camera, sidecar

    def denoiser(self):
        """A render's way through ``render.denoise`` (before the camera): the identity when off."""
        return self.shot.denoise if self.spec.render.denoise != "off" else (lambda stokes: stokes)

    def expose(self, stokes0: np.ndarray) -> None:
        """The gain from the first dose: fixed, or the clean frame's (auto); the clean capture with it."""
        if self.clean_stokes is not None:
            with _timed(self.t, "denoise"):
                self.clean_stokes = self.denoiser()(self.clean_stokes)
        self.gain = exposure_gain(self.spec, stokes0, self.clean_stokes, self.clean,
                                  frame_clean=lambda: frame_clean_stokes(self.shot, self.seed, self.spp))

    def finish(self, i: int, crop_placement, stokes: np.ndarray) -> Capture:
        """Dose ``i``'s sample from its render ``stokes``, denoised: developed by the camera model
        (noise seeded per dose), with its sidecar; the first also fixes the gain and makes the clean
        capture."""
        spec, view, k = self.spec, self.view, self.ks[i]
        if i == 0:
            self.expose(stokes)
            images, raw, self.clean_images, self.clean_raw = develop_images(spec, stokes, self.clean_stokes, self.gain,
                                                                            self.seed, k, self.clean)
            self.common = self.sidecar_common(crop_placement, raw is not None)
        else:
            images, raw = develop(spec, stokes, self.gain, [self.seed, k, 1])
        name = f"{self.obj}_{view}_{k}"
        m = self.meta(name, self.mediums[i], k, images)
        if self.multi:
            sidecar.add(m, "series_pass", {"doses_ml": self.doses, "k": self.ks, "seed": self.seed, "note": SERIES_NOTE})
        if i == 0 and self.clean_stokes is not None:
            name0 = f"{self.obj}_{view}_0"
            self.clean_capture = Capture(name0, self.clean_images, self.clean_images, self.gt,
                                         self.meta(name0, self.shot.clean_medium, 0, self.clean_images), self.t,
                                         self.clean_raw, self.clean_stokes.astype(np.float32))
        return Capture(name, images, self.clean_images, self.gt, m, self.t, raw, stokes.astype(np.float32))

    def sidecar_common(self, crop_placement, mosaic: bool) -> dict:
        """What every sample's sidecar of this pass shares (:class:`sidecar.SampleFacts`)."""
        spec, shot, placed, gt = self.spec, self.shot, self.shot.placed, self.gt
        sensor = sensor_entry(spec, self.gain, self.render_spec.image_size_px,
                              camera.MOSAIC_ANGLES_DEG if mosaic else None)
        return dict(obj=self.obj, shot=shot, placed=placed, seed=self.seed, spp=self.eff_spp, variant=self.info.variant,
                    camera=shot.camera.to_dict(), sensor=sensor, mesh_sha256=mesh_sha256(placed.mesh),
                    texture=self.texture, mask_fraction=float(gt.mask.mean()), versions=sidecar.versions(self.info),
                    denoise=denoise_entry(spec.render, self.eff_spp, (spec.width_px, spec.height_px)),
                    quality=quality_entry(spec), crop=sidecar.crop_entry(spec, crop_placement, shot.margin_px))

    def meta(self, name: str, coeffs: MediumCoefficients, kk: int, imgs: np.ndarray) -> dict:
        return sidecar.sample_sidecar(sidecar.SampleFacts(name=name, kk=kk, coeffs=coeffs, images=imgs,
                                                          lighting_spectrum=spectrum_effect(self.spec, coeffs),
                                                          **self.common))
