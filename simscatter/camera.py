"""The polarization camera after the optics: micro-polarizers, mosaic, and sensor noise (numpy only).

Input is the grayscale Stokes render (S0, S1, S2 in radiance units); output the four micro-polarizer
images as image values in [0, 1] (1 = full well), exactly what the dataset stores.

- Micro-polarizers with a finite extinction ratio ER (pass/block transmittance; IMX250MZR ~300:1 at
  525 nm in the rig, ``camera.extinction_ratio`` in scenes/mus_polar3d.toml) are partial linear polarizers with principal transmittances 1 and
  1/ER: I_t = 0.5 [(1 + 1/ER) S0 + (1 - 1/ER)(S1 cos 2t + S2 sin 2t)]. ER = inf gives the ideal
  images exactly; the DoP computed from the four images shrinks by (ER - 1) / (ER + 1).
- Division-of-focal-plane mosaic: each sensor pixel sits behind one polarizer of the 2x2 pattern
  MOSAIC_ANGLES_DEG ([[90, 45], [135, 0]], as polanalyser reads this sensor). ``mosaic`` samples a
  Stokes render at sensor resolution through it; ``split`` takes every second pixel, as the real
  pipeline does, so each angle image is shifted by one sensor pixel (half an output pixel).
- Sensor: electrons = value x full well + dark current x exposure; Poisson shot noise, Gaussian read
  noise, clipping at the full well, quantization to ``bit_depth`` bits. Seeded (numpy PCG64).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .polar import ANGLES_DEG, four_angles

#: Polarizer angle [deg] of each pixel of a 2x2 super-pixel, (row, column), IMX250MZR.
MOSAIC_ANGLES_DEG = ((90, 45), (135, 0))


def analyzer_images(stokes: np.ndarray, extinction_ratio=(np.inf,) * 4) -> np.ndarray:
    """(..., >=3) S0, S1, S2 -> (..., 4) I0, I45, I90, I135 through partial polarizers.

    ``extinction_ratio``: one value or one per angle (0, 45, 90, 135), each >= 1 (inf = ideal)."""
    er = np.broadcast_to(np.asarray(extinction_ratio, dtype=float), (4,))
    if np.any(~(er >= 1.0)):
        raise ValueError(f"extinction ratios must be >= 1 (inf = ideal), got {er.tolist()}")
    leak = 1.0 / er                          # 0 for an ideal polarizer
    # 0.5 [(1 + l) S0 + (1 - l) lin] = (1 - l) I_ideal + l S0: bit-identical to the ideal when l = 0
    return (1.0 - leak) * four_angles(stokes) + leak * stokes[..., 0, None]


def dolp_scale(extinction_ratio: float) -> float:
    """How much a polarizer of this extinction ratio scales the measured DoP: (ER - 1) / (ER + 1)."""
    return 1.0 if np.isinf(extinction_ratio) else (extinction_ratio - 1.0) / (extinction_ratio + 1.0)


def _angle_index(angle_deg: int) -> int:
    return ANGLES_DEG.index(angle_deg)


def mosaic(stokes_full: np.ndarray, extinction_ratio=(np.inf,) * 4) -> np.ndarray:
    """(2H, 2W, >=3) Stokes at sensor resolution -> (2H, 2W) raw intensities, each pixel through
    its own polarizer of MOSAIC_ANGLES_DEG."""
    if stokes_full.shape[0] % 2 or stokes_full.shape[1] % 2:
        raise ValueError(f"a mosaic needs even sensor dimensions, got {stokes_full.shape[:2]}")
    four = analyzer_images(stokes_full, extinction_ratio)
    raw = np.empty(stokes_full.shape[:2])
    for r in range(2):
        for c in range(2):
            raw[r::2, c::2] = four[r::2, c::2, _angle_index(MOSAIC_ANGLES_DEG[r][c])]
    return raw


def split(raw: np.ndarray) -> np.ndarray:
    """(2H, 2W) raw mosaic -> (H, W, 4) I0, I45, I90, I135 (every second pixel per angle)."""
    if raw.shape[0] % 2 or raw.shape[1] % 2:
        raise ValueError(f"a mosaic has even dimensions, got {raw.shape}")
    out = np.empty((raw.shape[0] // 2, raw.shape[1] // 2, 4), dtype=raw.dtype)
    for r in range(2):
        for c in range(2):
            out[..., _angle_index(MOSAIC_ANGLES_DEG[r][c])] = raw[r::2, c::2]
    return out


@dataclass(frozen=True)
class SensorNoise:
    """Sensor noise in electrons [e-]; ``exposure_s`` only scales the dark current. Built from the
    scene's camera by :func:`simscatter.simulate.sensor_noise`."""
    full_well_e: float             # the values and their sources: the scene's [camera] section
    read_noise_e: float            # (simscatter/config.py CameraSpec; scenes/mus_polar3d.toml)
    dark_current_e_per_s: float
    exposure_s: float
    bit_depth: int

    def __post_init__(self):
        for name in ("full_well_e", "read_noise_e", "dark_current_e_per_s", "exposure_s"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0) or (name == "full_well_e" and v <= 0):
                raise ValueError(f"{name} = {v} must be finite and >= 0 (full well > 0)")
        if self.bit_depth not in (8, 10, 12, 16):
            raise ValueError(f"bit_depth = {self.bit_depth}; choose 8, 10, 12 or 16")

    @property
    def levels(self) -> int:
        return 2 ** self.bit_depth - 1

    def expected(self, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean and variance of the output value for a noise-free input value (before clipping):
        signal + dark electrons, shot + read noise, plus the uniform quantization error."""
        mu_e = np.asarray(value, float) * self.full_well_e + self.dark_current_e_per_s * self.exposure_s
        var_e = mu_e + self.read_noise_e ** 2
        return mu_e / self.full_well_e, var_e / self.full_well_e ** 2 + 1.0 / (12.0 * self.levels ** 2)

    def apply(self, value: np.ndarray, seed) -> np.ndarray:
        """Noisy, clipped, quantized image values in [0, 1] for noise-free values (any shape)."""
        rng = np.random.default_rng(seed)
        mu_e = np.clip(np.asarray(value, float), 0.0, None) * self.full_well_e
        mu_e = mu_e + self.dark_current_e_per_s * self.exposure_s
        e = rng.poisson(mu_e).astype(float) + rng.normal(0.0, self.read_noise_e, mu_e.shape)
        dn = np.round(np.clip(e / self.full_well_e, 0.0, 1.0) * self.levels)
        return dn / self.levels


def auto_gain(clean_images: np.ndarray, percentile: float = 99.5, target: float = 0.8) -> float:
    """The operator's exposure: image value per unit radiance that puts the ``percentile`` of the
    clean capture's four images at ``target`` of full scale."""
    ref = float(np.percentile(np.asarray(clean_images, float), percentile))
    if not np.isfinite(ref) or ref <= 0:
        raise ValueError("the clean capture is black; cannot set the exposure from it")
    return target / ref
