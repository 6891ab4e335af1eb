"""The sample's JSON sidecar (``MuS-Polar3D_Mat/<name>.json``): its schema and the conventions text.

Everything needed to reproduce the sample and to read its files: scene, material, medium, camera,
sensor, pose, mesh, texture, seed, versions, and :data:`CONVENTIONS`, the definitions of the frames
and encodings the files use. Every key is placed here: :func:`sample_sidecar` builds the sidecar from
what the capture computed, and the later stages add theirs through :func:`add` (only the keys of
:data:`LATER_KEYS`); :mod:`simscatter.writers.mus_polar3d` writes it.
"""
from __future__ import annotations

import platform
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import __version__
from ..priors import CONVENTIONS as _PRIOR_CONVENTIONS
from ..shapes import VIEWS, procedural_object
from .naming import K_RULE

CONVENTIONS = {
    "stokes_frame": "x = image right, y = image up, as the camera looks at the scene (Mitsuba stokes.cpp)",
    "polarizer_angles": "t in {0,45,90,135} deg counter-clockwise from image right; "
                        "I_t = 0.5 (S0 + S1 cos 2t + S2 sin 2t); S0 = I0 + I90 = I45 + I135",
    "normals": "unit normals in the camera frame: x right, y up, z towards the camera; "
               "Normal_gt = round((n + 1) / 2 * 255), 0 off the mask",
    "depth": "camera-frame z distance from the pinhole to the surface point [m], 0 off the mask",
    "images": "linear, gain * I_t through the micro-polarizers (camera.extinction_ratio), clipped to [0, 1] "
              "(1 = full well); with camera.noise, shot/read/dark noise and quantization; gain in sensor",
    "raw": "MuS-Polar3D_Raw/<Object>_<view>/<name>.bmp (8-bit) or .png (12-bit values in 16-bit): the "
           "2448x2048 mosaic, pixel (r, c) behind the polarizer mosaic_angles_deg[r % 2][c % 2]",
    "grayscale": "S_k weighted by camera.spectral_response (simscatter_sensor): integral R S_k dl / integral R dl",
    "medium_phase": "scene's medium.phase: 'mie' = full Mie scattering matrix of the emulsion (s11, s12, "
                    "s33, s34 per wavelength, polarizing); 'hg' = Henyey-Greenstein with the Mie g at 550 nm "
                    "(unpolarized control)",
    "medium_spectra": "sigma_t and albedo on 360-830 nm in 10 nm steps; 360-370 nm reuse 380 nm",
    "dose_index": K_RULE,
    "mat_keys": _PRIOR_CONVENTIONS,  # AoLP, DoLP and the polarization priors (simscatter/priors.py)
    "series_pass": "present when the sample's dose was rendered in one pass with other doses of the same "
                   "object-view (simscatter_tank's dose series, docs/dose-series.md): doses_ml, k and the seed "
                   "of the pass; each dose is unbiased, their render noise is correlated",
}

def versions(backend) -> dict:
    """The software that made the sample; ``backend``: :func:`simscatter.render.variant.setup`'s info."""
    import scipy
    import trimesh
    return {"simscatter": __version__, "mitsuba": backend.mitsuba_version, "drjit": backend.drjit_version,
            "numpy": np.__version__, "scipy": scipy.__version__, "trimesh": trimesh.__version__,
            "python": platform.python_version()}


#: the keys the stages after a capture add (:func:`add`), and which stage: a shared dose-series pass
#: (``capture_series``), the separated images (``separation``), the oracle's truth maps
#: (``object_view``), a sweep or pretraining job (``sweep/worker``)
LATER_KEYS = ("series_pass", "separation", "truth", "sweep")


def add(meta: dict, key: str, entry: dict) -> None:
    """Add a later stage's entry (:data:`LATER_KEYS`) to a sample's sidecar."""
    if key not in LATER_KEYS:
        raise KeyError(f"'{key}' is not a sidecar key a later stage adds ({', '.join(LATER_KEYS)})")
    meta[key] = entry


def rendered_as(seed: int, spp: int, render) -> dict:
    """A derived image's ``rendered_as``: the seed, spp and denoiser (the scene's ``render`` section) of
    the sample it was rendered as."""
    den = "off" if render.denoise == "off" else f"{render.denoise} {render.denoise_images} {render.denoise_quality}"
    return {"seed": int(seed), "spp": int(spp), "denoise": den, "as": "the sample's own render: its seed, spp and denoiser"}


def procedural_entry(shape: str) -> dict | None:
    """The sidecar's ``mesh.procedural``: the generator, seed and drawn parameters of a procedural
    object (simscatter/procedural.py), None for a built-in shape or a mesh file."""
    proc = procedural_object(shape)
    if proc is None:
        return None
    return {"generator": proc.generator, "seed": proc.seed, "params": proc.params,
            "module": "simscatter.procedural (deterministic per generator and seed)"}


def crop_entry(spec, placement: dict | None = None, margin_px=(0, 0, 0, 0)) -> dict | None:
    """The sidecar's ``crop``: the window the images hold, in the frame's pixels, the window's own
    intrinsics (the frame's principal point moved by the offset), the denoiser's context around it
    (rendered, denoised, cut) and how it was placed; None for the whole frame."""
    if spec.crop is None:
        return None
    x, y, w, h = spec.crop
    return {"x_px": x, "y_px": y, "width_px": w, "height_px": h,
            "frame_width_px": spec.width_px, "frame_height_px": spec.height_px,
            "principal_point_px": [spec.width_px / 2.0 - x, spec.height_px / 2.0 - y],
            "pixels": "the frame's: same camera, pitch, exposure gain, sensor model and ground truth rays "
                      "(Mitsuba film crop)",
            "denoiser_margin_px": list(margin_px), "placement": placement}


@dataclass(frozen=True)
class SampleFacts:
    """Everything a sample's sidecar is built from (:func:`sample_sidecar`): what the capture made
    and measured. ``shot``: the :class:`simscatter.simulate.Shot` (spec, material, view); ``placed``:
    its object in the tank; ``coeffs``: the medium of this sample (turbid or clean)."""
    name: str
    obj: str
    shot: object
    placed: object
    kk: int
    coeffs: object
    seed: int
    spp: int
    variant: str
    camera: dict
    sensor: dict
    mesh_sha256: str
    texture: dict
    mask_fraction: float
    images: np.ndarray
    lighting_spectrum: dict
    versions: dict
    denoise: dict
    quality: dict | None = None
    crop: dict | None = None


def sample_sidecar(facts: SampleFacts) -> dict:
    """One sample's sidecar from its :class:`SampleFacts` (the later stages' keys: :func:`add`)."""
    f = facts
    shot, placed, obj = f.shot, f.placed, f.obj
    spec = shot.spec
    mesh = placed.mesh
    return {
        "name": f.name, "object": obj, "view": shot.view, "dose_index": f.kk, "dose_ml": f.coeffs.dose_ml,
        "seed": f.seed, "spp": f.spp, "variant": f.variant, "quality": f.quality, "denoise": f.denoise,
        "scene": spec.to_dict(), "scene_file": Path(spec.source).name if spec.source else "",
        "material": shot.material.to_dict(),
        "medium": f.coeffs.to_dict(),
        "lighting_spectrum": f.lighting_spectrum,
        "camera": f.camera,
        "crop": f.crop,
        "sensor": f.sensor,
        "object_pose": {"rotation": placed.rotation.tolist(), "yaw_deg": spec.object.yaw_deg,
                        "tilt_deg": spec.object.tilt_deg, "offset_m": list(spec.object.offset_m),
                        "rotation_about": "tank centre", "view_axis_angle_deg": list(VIEWS[shot.view])},
        "mesh": {"source": spec.object.shape, "vertices": int(len(mesh.vertices)),
                 "faces": int(len(mesh.faces)), "normalised_sha256": f.mesh_sha256,
                 "size_m": spec.object.size_m,
                 "albedo": placed.albedo, "procedural": procedural_entry(spec.object.shape)},
        "texture": f.texture,
        "mask_fraction": f.mask_fraction,
        "saturated_fraction": float((f.images >= 1.0).any(axis=-1).mean()),
        "clean_reference": f"{obj}_{shot.view}_0",
        "conventions": CONVENTIONS,
        "versions": f.versions,
    }


#: every sidecar key and what it holds, one row per line of the table in docs/output-formats.md
#: (keys, space-separated; what, Markdown): the keys of :func:`sample_sidecar`, then
#: :data:`LATER_KEYS`. ``make docs`` writes the table from it and refuses a key the sidecar has and
#: this lacks, or the reverse (simscatter/_docs.py)
KEY_TABLE = (
    ("name object view dose_index dose_ml", "the sample (k = `dose_index`)"),
    ("seed spp variant", "render seed, samples per pixel, the Mitsuba variant"),
    ("quality",
     "the quality preset (`preset`), the keys the scene set over it (`overridden`) and the preset's errors "
     "measured against the converged references (`measured`; null when overridden or `custom`; "
     "[quality.md](quality.md))"),
    ("denoise",
     '`{"method": "off"}`, or the denoiser, its options and the biases measured at this setting (`bias_measured`, '
     "`bias_setting`)"),
    ("scene scene_file", "the whole validated scene (bases merged) and the scene file's name"),
    ("material", "the material as used"),
    ("medium",
     "the spectral coefficients of this sample's water (sigma_s, sigma_a, g per wavelength, NTU, volume fraction)"),
    ("lighting_spectrum",
     "the illuminant's grey-card ratio against flat light and the response-weighted extinction with and without it"),
    ("camera", "the camera geometry of the whole frame (pinhole, field of view, standoff, intrinsics)"),
    ("crop",
     "null for a whole frame; for a crop (`--crop`, `render.crop_px`): the window in frame pixels (`x_px`, `y_px` "
     "from the top-left, `width_px`, `height_px`), the frame's size, the window's principal point, the denoiser's "
     "context rendered around it and cut (`denoiser_margin_px`: left, top, right, bottom) and how it was placed "
     "(`placement`: seed, object fraction by the traced mask, the rule)"),
    ("sensor", "exposure, `gain_per_radiance`, extinction ratios, mosaic, render size, noise and its seed"),
    ("object_pose", "rotation, yaw, tilt, offset, the view's axis and angle"),
    ("mesh",
     "source, vertex and face counts, sha256 of the normalised mesh, size, albedo source; `procedural`: a "
     "procedural object's generator, seed and drawn parameters (null otherwise)"),
    ("texture", "the level asked for, its seed, the measured LBP statistic and its class"),
    ("mask_fraction saturated_fraction",
     "shares of the image (the frame, or the crop) on the object and clipped at 1"),
    ("clean_reference", "the name of the k = 0 sample"),
    ("conventions", "the frames and encodings below, and `mat_keys`"),
    ("versions", "simscatter, Mitsuba, Dr.Jit, numpy, scipy, trimesh, Python"),
    ("sweep", "(sweep, pretrain) the seed derivation, correlated sampling, the drawn parameters (`sampled`)"),
    ("series_pass", "(a dose rendered in one pass with others) the pass's doses, k and seed"),
    ("separation",
     "(with `--separate`) the two keys' definitions, and `rendered_as`: the seed, spp and denoiser its renders "
     "went through (the sample's own)"),
    ("truth", "(`sweep --truth`) the truth file and `rendered_as`, as for `separation`"),
)


def texture_entry(spec, lbp: float | None) -> dict:
    """The sidecar's ``texture``: the level asked for, its pattern's seed and the measured statistic."""
    from .. import texture
    level = spec.object.texture
    return {"level": level, "seed": spec.object.texture_seed if level != "none" else None,
            "amplitude": texture.AMPLITUDE.get(level, 0.0),
            "lbp_var_8_1_dn2": lbp, "lbp_class": texture.level_of(lbp) if lbp is not None else None,
            "lbp_measured_on": "imaged albedo at this frame's size, mask eroded by 1 px (texture.py)"}
