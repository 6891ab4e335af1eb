"""Denoising of the rendered Stokes images (scene keys ``render.denoise``, ``denoise_images``,
``denoise_quality``; the quality presets choose them: docs/quality.md).

``"oidn"``: Intel Open Image Denoise (its RT filter in HDR mode; Áfra, Intel 2019-2024, through the
``pyoidn`` binding; its trained weights ship inside the library, nothing is downloaded) applied to
ideal analyzer images of each render (the turbid sample and its clean reference), which are
non-negative for every physical Stokes vector:

- ``"three"``: the 0, 60 and 120 deg images as the three channels of one colour image. Three
  analyzers 60 deg apart fix S0, S1 and S2 exactly (S0 = 2/3 (I0 + I60 + I120), S1 = 2/3 (2 I0 - I60
  - I120), S2 = 2 (I60 - I120) / sqrt 3), and one call lets the filter see them together;
- ``"four"``: the camera's own I0, I45, I90, I135, one call each; S0..S2 are their least-squares
  Stokes vector (S0 = (I0 + I45 + I90 + I135) / 2, S1 = I0 - I90, S2 = I45 - I135).

S1 and S2 are scaled down where their degree of linear polarization would pass 1, and S3, which
no analyzer of the camera sees, is kept as rendered.
It runs before the sensor model (gain, shot and read noise, quantization), so the sensor's own
noise stays in the images. No albedo or normal guides: the only noise-free guides this project
has are the traced ground truth, and a denoiser guided by the object's outline and normals would
draw them into turbid frames where the medium hides them, leaking ground truth into the very
images descattering methods are scored on.

A denoiser is biased. Its bias on S0, DoP and AoP, measured by ``python -m simscatter.bench
--quality`` against converged reference windows (:mod:`simscatter.reference`), is kept in
``render/data/denoise_bias.json`` and copied into every sidecar of a denoised capture.
``simscatter validate`` never denoises.
"""
from __future__ import annotations

from functools import cache

import numpy as np

from ._paths import recorded
from .polar import analyzer_images, four_angles

METHODS = ("off", "oidn")
BIAS_FILE = "denoise_bias.json"


def _oidn():
    try:
        import pyoidn
    except ImportError as exc:   # a dependency of the package: only a broken install gets here
        raise RuntimeError("render.denoise = \"oidn\" needs the pyoidn package (pip install pyoidn)") from exc
    return pyoidn


#: which analyzer images go through the denoiser: "four" (0/45/90/135 deg, one call each, the
#: camera's own angles) or "three" (0/60/120 deg, non-negative, which fix S0-S2 exactly, as the
#: three channels of one colour call: 3.8x faster, but with 1.3-2.3x the four's DoP error on the
#: backdrop, BENCHMARKS.md "Quality")
IMAGES = ("four", "three")
#: OIDN's quality modes (its RT filter's ``quality``)
QUALITIES = ("high", "balanced", "fast")
#: the "three" images' analyzer angles [deg]
THREE_ANGLES_DEG = (0, 60, 120)


def _from_analyzers3(i: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """S0, S1, S2 from the 0/60/120 deg images (the inverse of ``analyzer_images`` at those angles)."""
    s0 = (2.0 / 3.0) * i.sum(axis=-1)
    s1 = (2.0 / 3.0) * (2.0 * i[..., 0] - i[..., 1] - i[..., 2])
    s2 = (i[..., 1] - i[..., 2]) / np.sin(np.radians(120.0))
    return s0, s1, s2


def denoise_stokes(stokes: np.ndarray, method: str, images: str = "four", quality: str = "high") -> np.ndarray:
    """(h, w, 4) S0..S3 -> the same, denoised by ``method`` (one of :data:`METHODS`) on the analyzer
    ``images`` (:data:`IMAGES`) at OIDN ``quality`` (:data:`QUALITIES`)."""
    if method not in METHODS:
        raise ValueError(f"render.denoise = {method!r}: choose one of {', '.join(METHODS)}")
    if images not in IMAGES:
        raise ValueError(f"render.denoise_images = {images!r}: choose one of {', '.join(IMAGES)}")
    if quality not in QUALITIES:
        raise ValueError(f"render.denoise_quality = {quality!r}: choose one of {', '.join(QUALITIES)}")
    if method == "off":
        return stokes
    stokes = np.asarray(stokes, dtype=np.float64)
    if stokes.ndim != 3 or stokes.shape[2] < 3:
        raise ValueError(f"expected (h, w, >=3) Stokes images, got shape {stokes.shape}")
    if not np.all(np.isfinite(stokes)):
        raise ValueError("the render has NaN or Inf pixels; refusing to denoise them")
    oidn = _oidn()
    result = stokes.copy()
    if images == "three":
        rgb = np.ascontiguousarray(np.maximum(analyzer_images(stokes, THREE_ANGLES_DEG), 0.0), dtype=np.float32)
        den = np.maximum(np.asarray(oidn.denoise(rgb, hdr=True, quality=quality), dtype=np.float64), 0.0)
        s0, s1, s2 = _from_analyzers3(den)
    else:
        out = []
        for im in np.moveaxis(np.maximum(four_angles(stokes), 0.0), -1, 0):
            rgb = np.ascontiguousarray(np.repeat(im[..., None], 3, axis=2), dtype=np.float32)
            den = oidn.denoise(rgb, hdr=True, quality=quality)
            out.append(np.maximum(np.asarray(den, dtype=np.float64).mean(axis=2), 0.0))
        i0, i45, i90, i135 = out
        s0, s1, s2 = 0.5 * (i0 + i45 + i90 + i135), i0 - i90, i45 - i135
    result[..., 0] = s0
    # denoised images need not make a physical Stokes vector: keep the linear DoP <= 1
    shrink = np.minimum(1.0, s0 / np.maximum(np.hypot(s1, s2), 1e-30))
    result[..., 1] = s1 * shrink
    result[..., 2] = s2 * shrink
    if not np.all(np.isfinite(result)):
        raise RuntimeError("the denoiser returned NaN or Inf pixels")
    return result


def denoise_as(stokes: np.ndarray, render) -> np.ndarray:
    """``stokes`` through the denoiser a scene's ``render`` section asks for (``denoise``,
    ``denoise_images``, ``denoise_quality``): the one call a capture and its truth renders share."""
    return denoise_stokes(stokes, render.denoise, render.denoise_images, render.denoise_quality)


@cache
def measured_bias() -> dict | None:
    """The bench's measurement of the denoiser's biases (None if it was never recorded)."""
    return recorded(BIAS_FILE)


#: the frames the quality benchmark measures on [px]: the full frame (its reference windows are crops
#: of it at full pitch, so a crop's pixels are measured too) and the preview's quarter size
MEASURED_FRAMES = {(1224, 1024): "", (306, 256): " (preview size)"}


def setting_label(spp: int, method: str, images: str, quality: str, frame_px=(1224, 1024)) -> str | None:
    """The quality benchmark's name of a setting (its rows in ``denoise_bias.json``) at a frame of
    ``frame_px`` (width, height); None for a frame it does not measure."""
    size = MEASURED_FRAMES.get(tuple(frame_px))
    if size is None:
        return None
    return (f"{spp} spp, off" if method == "off" else f"{spp} spp, {method} {images} {quality}") + size


def sidecar_entry(render, spp: int, frame_px=(1224, 1024)) -> dict:
    """The sidecar's ``denoise`` for a scene's ``render`` section at ``spp`` on a frame of ``frame_px``
    (width, height; a crop's frame): what was applied and the biases the quality benchmark measured
    for this setting at this frame size (None where it was not measured)."""
    method, images, quality = render.denoise, render.denoise_images, render.denoise_quality
    if method == "off":
        return {"method": "off"}
    from importlib.metadata import version
    from pyoidn.version import oidn_version
    measured = measured_bias()
    label = setting_label(spp, method, images, quality, frame_px)
    bias = (measured or {}).get("settings", {}).get(label) if label else None
    what = ("the 0/60/120 deg analyzer images of each render as one colour image" if images == "three"
            else "the four 0/45/90/135 deg analyzer images of each render, one call each")
    return {"method": method, "library": f"Intel Open Image Denoise {oidn_version} (pyoidn {version('pyoidn')})",
            "filter": f"RT, hdr, quality {quality}, no auxiliary images", "images": images, "quality": quality,
            "applied_to": f"{what} (turbid and clean), before the sensor model",
            "bias_measured": bias,
            "bias_setting": label or f"{spp} spp, {method} {images} {quality} at {frame_px[0]}x{frame_px[1]} px "
                                     "(not a frame size the quality benchmark measures)",
            "bias_source": "render/data/denoise_bias.json (python -m simscatter.bench --quality --record)"}
