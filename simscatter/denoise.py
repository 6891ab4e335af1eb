"""Optional denoising of the rendered Stokes images (scene key ``render.denoise``; off by default).

``"oidn"``: Intel Open Image Denoise (its RT filter, HDR mode, high quality; Áfra, Intel 2019-2024,
through the ``pyoidn`` binding; its trained weights ship inside the library, nothing is
downloaded) applied to the four ideal analyzer images I0, I45, I90, I135 of each render (the
turbid sample and its clean reference), which are non-negative for every physical Stokes vector;
S0, S1 and S2 are then their least-squares Stokes vector (S0 = (I0 + I45 + I90 + I135) / 2,
S1 = I0 - I90, S2 = I45 - I135; S1 and S2 scaled down where their degree of linear polarization
would pass 1) and S3, which no analyzer of the camera sees, is kept as rendered.
It runs before the sensor model (gain, shot and read noise, quantization), so the sensor's own
noise stays in the images. No albedo or normal guides: the only noise-free guides this project
has are the traced ground truth, and a denoiser guided by the object's outline and normals would
draw them into turbid frames where the medium hides them, leaking ground truth into the very
images descattering methods are scored on.

A denoiser is biased. Its bias on S0, DoP and AoP, measured by ``python -m simscatter.bench
--denoise`` against a converged render, is kept in ``render/data/denoise_bias.json`` and copied
into every sidecar of a denoised capture. ``simscatter validate`` never denoises.
"""
from __future__ import annotations

import json
from functools import cache
from importlib import resources

import numpy as np

from .polar import four_angles

METHODS = ("off", "oidn")
BIAS_FILE = "denoise_bias.json"


def _oidn():
    try:
        import pyoidn
    except ImportError as exc:   # a dependency of the package: only a broken install gets here
        raise RuntimeError("render.denoise = \"oidn\" needs the pyoidn package (pip install pyoidn)") from exc
    return pyoidn


def denoise_stokes(stokes: np.ndarray, method: str) -> np.ndarray:
    """(h, w, 4) S0..S3 -> the same, denoised by ``method`` (one of :data:`METHODS`)."""
    if method not in METHODS:
        raise ValueError(f"render.denoise = {method!r}: choose one of {', '.join(METHODS)}")
    if method == "off":
        return stokes
    stokes = np.asarray(stokes, dtype=np.float64)
    if stokes.ndim != 3 or stokes.shape[2] < 3:
        raise ValueError(f"expected (h, w, >=3) Stokes images, got shape {stokes.shape}")
    if not np.all(np.isfinite(stokes)):
        raise ValueError("the render has NaN or Inf pixels; refusing to denoise them")
    oidn = _oidn()
    images = np.maximum(four_angles(stokes), 0.0)
    out = []
    for im in np.moveaxis(images, -1, 0):
        rgb = np.ascontiguousarray(np.repeat(im[..., None], 3, axis=2), dtype=np.float32)
        den = oidn.denoise(rgb, hdr=True, quality="high")
        out.append(np.maximum(np.asarray(den, dtype=np.float64).mean(axis=2), 0.0))
    i0, i45, i90, i135 = out
    result = stokes.copy()
    result[..., 0] = 0.5 * (i0 + i45 + i90 + i135)
    s1, s2 = i0 - i90, i45 - i135
    # independently denoised pairs need not sum to the same S0: keep the linear DoP <= 1
    shrink = np.minimum(1.0, result[..., 0] / np.maximum(np.hypot(s1, s2), 1e-30))
    result[..., 1] = s1 * shrink
    result[..., 2] = s2 * shrink
    if not np.all(np.isfinite(result)):
        raise RuntimeError("the denoiser returned NaN or Inf pixels")
    return result


@cache
def measured_bias() -> dict | None:
    """The bench's measurement of the denoiser's bias (None if it was never recorded)."""
    path = resources.files("simscatter.render") / "data" / BIAS_FILE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None


def sidecar_entry(method: str) -> dict:
    """The sidecar's ``denoise``: what was applied and the bias measured for it."""
    if method == "off":
        return {"method": "off"}
    from importlib.metadata import version
    from pyoidn.version import oidn_version
    return {"method": method, "library": f"Intel Open Image Denoise {oidn_version} (pyoidn {version('pyoidn')})",
            "filter": "RT, hdr, quality high, no auxiliary images",
            "applied_to": "the four ideal analyzer images of each render (turbid and clean), before the sensor model",
            "bias_measured": measured_bias()}
