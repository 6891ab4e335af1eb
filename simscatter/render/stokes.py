"""One Stokes render per capture: S0..S3 for every pixel at once.

Stokes frame (Mitsuba's stokes.cpp): x = image right, y = image up, as the camera looks at the scene;
S1 = I(0) - I(90), S2 = I(45) - I(135), angles counter-clockwise from image right.
Scenes render with ``simscatter_sensor`` (:mod:`.sensor`): grayscale S_k weighted by the camera's
spectral response, after the film's RGB. Mitsuba's own ``stokes`` integrator (tests) writes each S_k
as linear sRGB; its grayscale is the luminance Y.
"""
from __future__ import annotations

import numpy as np

from ..spectra import LUMINANCE



#: the most Monte Carlo samples (pixels x spp) one ``mi.render`` launch may take: Mitsuba's limit for
#: its JIT variants (2^32 - 1, 32-bit indices). Past it Mitsuba splits the launch itself, and its
#: multi-pass path's peak memory grows with the sample count instead of falling (Mitsuba issues
#: #1353, #1576: out of GPU memory just past 2^32 samples), so :func:`render_stokes` splits first
MAX_SAMPLES_PER_LAUNCH = 2**32 - 1


def pass_plan(spp: int, pixels: int, limit: int = MAX_SAMPLES_PER_LAUNCH, keeps=lambda k: True) -> list[int]:
    """Samples per pixel of each launch of a ``spp`` render of ``pixels`` pixels: one launch when
    pixels x spp <= ``limit``; else the fewest near-equal passes under it when the sampler keeps
    their counts (``keeps(k)``: a stratified sampler rounds to a square), else the fewest equal
    passes whose count it keeps (up to 4x as many), else the near-equal ones (rounded by it)."""
    per = limit // max(pixels, 1)
    if per < 1:
        raise ValueError(f"{pixels} pixels exceed {limit} samples per launch even at 1 spp")
    n_min = -(-spp // per)
    if n_min <= 1:
        return [spp]
    base, extra = divmod(spp, n_min)
    near = [base + 1] * extra + [base] * (n_min - extra)
    if all(keeps(k) for k in set(near)):
        return near
    for n in range(n_min + 1, min(4 * n_min, spp) + 1):
        if spp % n == 0 and keeps(spp // n):
            return [spp // n] * n
    return near


def pass_seed(seed: int, k: int) -> int:
    """The render seed of pass ``k`` of a split render (a 32-bit hash of (seed, k): distinct passes,
    no overlap with the seeds of neighbouring captures)."""
    return int(np.random.SeedSequence([seed, k]).generate_state(1, np.uint32)[0])


def render_stokes(scene, seed: int, spp: int | None = None) -> np.ndarray:
    """Render and return (H, W, 4) float64 grayscale S0, S1, S2, S3 (radiance units), in passes
    when one launch would take too many samples (:func:`_render`)."""
    return _render(scene, seed, spp, _stokes)


def render_dose_series(scene, seed: int, spp: int | None = None) -> np.ndarray:
    """Render a dose series (``simscatter_tank`` with ``dose_count`` N inside ``simscatter_sensor``)
    and return (N, H, W, 4) float64 grayscale S0..S3 per dose, in the order of the integrator's doses."""
    return _render(scene, seed, spp, _dose_stokes)


def _render(scene, seed: int, spp: int | None, unpack) -> np.ndarray:
    """``unpack`` (film -> Stokes images) of the film of ``scene`` rendered with ``seed`` at ``spp`` (default: the
    sampler's count). One launch when pixels x spp <= :data:`MAX_SAMPLES_PER_LAUNCH`; else passes of
    :func:`pass_plan`, each its own launch with seed :func:`pass_seed`, averaged by their sample
    counts (the scene's sampler keeps its sample count)."""
    import mitsuba as mi
    sampler = scene.sensors()[0].sampler()
    requested, spp = spp, spp or sampler.sample_count()
    size = scene.sensors()[0].film().crop_size()
    pixels = int(size[0]) * int(size[1])

    def keeps(k: int) -> bool:
        sampler.set_sample_count(k)
        return sampler.sample_count() == k

    plan = pass_plan(spp, pixels, MAX_SAMPLES_PER_LAUNCH, keeps)
    if len(plan) == 1:
        return unpack(np.array(mi.render(scene, seed=seed, spp=requested or 0), dtype=np.float64))
    total, weight = 0.0, 0
    for k, n in enumerate(plan):
        img = np.array(mi.render(scene, seed=pass_seed(seed, k), spp=n), dtype=np.float64)
        used = sampler.sample_count()            # what the pass took (a stratified sampler rounds)
        total, weight = total + used * unpack(img), weight + used
    sampler.set_sample_count(spp)
    return total / weight


def _stokes(img: np.ndarray) -> np.ndarray:
    """S0..S3 grayscale of a film from one of the two Stokes integrators; no NaN or Inf."""
    if img.ndim == 3 and img.shape[2] == 7:      # simscatter_sensor: RGB + S0..S3 grayscale
        s = img[..., 3:7]
    elif img.ndim == 3 and img.shape[2] == 15:   # stokes: RGB + S0..S3 each as RGB
        s = np.stack([img[..., 3 + 3 * k: 6 + 3 * k] @ LUMINANCE for k in range(4)], axis=-1)
    else:
        raise RuntimeError(f"unexpected film layout {img.shape}; expected RGB + S0..S3 (grayscale or RGB)")
    return np.nan_to_num(s, nan=0.0, posinf=0.0, neginf=0.0)


def _dose_stokes(img: np.ndarray) -> np.ndarray:
    """(N, H, W, 4) S0..S3 per dose of a dose series' film (RGB, then S0..S3 of each dose); no NaN or Inf."""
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
