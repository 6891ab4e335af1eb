"""One Stokes render per capture: S0..S3 for every pixel at once.

Stokes frame (Mitsuba's stokes.cpp): x = image right, y = image up, as the camera looks at the scene;
S1 = I(0) - I(90), S2 = I(45) - I(135), angles counter-clockwise from image right.
Scenes render with ``simscatter_sensor`` (:mod:`.sensor`): grayscale S_k weighted by the camera's
spectral response, after the film's RGB. Mitsuba's own ``stokes`` integrator (tests) writes each S_k
as linear sRGB; its grayscale is the luminance Y.
"""
from __future__ import annotations

import numpy as np

#: Rec. 709 / sRGB luminance weights: Y of linear sRGB = CIE Y.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


def render_stokes(scene, seed: int, spp: int | None = None) -> np.ndarray:
    """Render and return (H, W, 4) float64 grayscale S0, S1, S2, S3 (radiance units)."""
    import mitsuba as mi
    img = np.array(mi.render(scene, seed=seed, spp=spp or 0), dtype=np.float64)
    if img.ndim == 3 and img.shape[2] == 7:      # simscatter_sensor: RGB + S0..S3 grayscale
        s = img[..., 3:7]
    elif img.ndim == 3 and img.shape[2] == 15:   # stokes: RGB + S0..S3 each as RGB
        s = np.stack([img[..., 3 + 3 * k: 6 + 3 * k] @ LUMINANCE for k in range(4)], axis=-1)
    else:
        raise RuntimeError(f"unexpected film layout {img.shape}; expected RGB + S0..S3 (grayscale or RGB)")
    return np.nan_to_num(s, nan=0.0, posinf=0.0, neginf=0.0)


def render_dose_series(scene, seed: int, spp: int | None = None) -> np.ndarray:
    """Render a dose series (``simscatter_tank`` with ``dose_count`` N inside ``simscatter_sensor``)
    and return (N, H, W, 4) float64 grayscale S0..S3 per dose, in the order of the integrator's doses."""
    import mitsuba as mi
    img = np.array(mi.render(scene, seed=seed, spp=spp or 0), dtype=np.float64)
    if img.ndim != 3 or img.shape[2] < 7 or (img.shape[2] - 3) % 4:
        raise RuntimeError(f"unexpected film layout {img.shape}; expected RGB + S0..S3 per dose")
    n = (img.shape[2] - 3) // 4
    s = np.moveaxis(img[..., 3:].reshape(img.shape[0], img.shape[1], n, 4), 2, 0)
    return np.nan_to_num(s, nan=0.0, posinf=0.0, neginf=0.0)


def sample_count(scene) -> int:
    """Samples per pixel of the scene's sampler (a stratified sampler rounds spp to a square)."""
    return int(scene.sensors()[0].sampler().sample_count())


def render_film(scene, seed: int) -> np.ndarray:
    """The film as Mitsuba writes it, (H, W, channels) float64: for scenes whose integrator is not
    a Stokes one (the naive benchmark's polarizer-sheet and AOV renders)."""
    import mitsuba as mi
    return np.array(mi.render(scene, seed=seed), dtype=np.float64)
