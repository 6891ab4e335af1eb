"""Stokes vectors <-> the four micro-polarizer images, AoLP, DoLP and the dataset's P channels.

Convention (one place, tested against a ``polarizer`` render): angle t is measured counter-clockwise
from image right as the camera sees the scene, and I_t = 0.5 (S0 + S1 cos 2t + S2 sin 2t).
Hence I0 + I90 = I45 + I135 = S0 (the paper's Eq. for S). Mitsuba's ``polarizer`` plugin turns
clockwise: its ``theta`` = -t.
"""
from __future__ import annotations

import numpy as np

ANGLES_DEG = (0, 45, 90, 135)


def analyzer_images(stokes: np.ndarray, angles_deg) -> np.ndarray:
    """(..., >=3) S0, S1, S2 -> (..., n) the ideal analyzer images I_t at the n ``angles_deg``."""
    s0, s1, s2 = stokes[..., 0], stokes[..., 1], stokes[..., 2]
    t = np.radians(np.asarray(angles_deg, float))
    return 0.5 * (s0[..., None] + s1[..., None] * np.cos(2 * t) + s2[..., None] * np.sin(2 * t))


def four_angles(stokes: np.ndarray) -> np.ndarray:
    """(..., >=3) S0, S1, S2 -> (..., 4) I0, I45, I90, I135."""
    return analyzer_images(stokes, ANGLES_DEG)


def stokes_from_images(images: np.ndarray) -> np.ndarray:
    """(..., 4) I0, I45, I90, I135 -> (..., 3) S0, S1, S2 as in the paper: S0 = I0 + I90."""
    i0, i45, i90, i135 = (images[..., k] for k in range(4))
    return np.stack([i0 + i90, i0 - i90, i45 - i135], axis=-1)


def dolp(stokes: np.ndarray) -> np.ndarray:
    s0 = stokes[..., 0]
    lin = np.hypot(stokes[..., 1], stokes[..., 2])
    return np.clip(np.divide(lin, s0, out=np.zeros_like(s0), where=s0 > 1e-12), 0.0, 1.0)


def aolp(stokes: np.ndarray) -> np.ndarray:
    """Angle of linear polarization [rad] in [0, pi), counter-clockwise from image right."""
    return np.mod(0.5 * np.arctan2(stokes[..., 2], stokes[..., 1]), np.pi)


def p_channels(images: np.ndarray) -> np.ndarray:
    """The dataset's P (H, W, 5): mean brightness (I0+I45+I90+I135)/4 = S0/2, cos 2AoP, sin 2AoP,
    DoP, and the unpolarized part (1 - DoP) S0 / 2 (same units as the mean brightness)."""
    s = stokes_from_images(images)
    p = dolp(s)
    phi = aolp(s)
    mean = images.mean(axis=-1)
    return np.stack([mean, np.cos(2 * phi), np.sin(2 * phi), p, (1.0 - p) * mean], axis=-1)
