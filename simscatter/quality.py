"""How far a capture is from the converged image: error figures against a reference rendered as
two independent halves (numpy only).

A reference's own noise is known from its halves a and b: the mean r = (a + b) / 2 has per-pixel
variance E[(a - b)^2] / 4. A test image t (independent of the reference) then has
E[(t - r)^2] = E[(t - truth)^2] + var(r), so the reference's share is subtracted from the mean
squared difference, and what remains is the test's own mean squared error (noise and bias alike).
The same holds, to first order, for DoP and AoP (their halves' differences give their variance).

Figures per region (a boolean mask), every one of them from Stokes images (..., 3 or 4: S0, S1,
S2[, S3]) before the sensor model:

- ``s0_rel_rmse``: sqrt(mean (t - r)^2 - mean var(r)) / mean r, the per-pixel relative error of S0;
- ``dop_rmse``: the same for the degree of linear polarization (absolute, no unit);
- ``aop_rmse_deg``: the same for the angle of linear polarization [deg], over the pixels whose
  reference DoP is at least ``AOP_MIN_DOP`` (elsewhere the angle is not defined by the light);
- ``s0_bias``, ``dop_bias``, ``aop_bias_deg``: the region means' differences (S0 relative);
- ``*_ref_floor``: the reference's own contribution that was subtracted (its standard deviation),
  so that a figure far below its floor reads as "not resolved by this reference".
"""
from __future__ import annotations

import numpy as np

from . import polar

#: the reference DoP below which the AoP error is not counted [-]
AOP_MIN_DOP = 0.05


def _msd_minus_floor(diff2: np.ndarray, floor2: np.ndarray) -> tuple[float, float]:
    """(sqrt(max(mean diff^2 - mean floor^2, 0)), sqrt(mean floor^2))."""
    d, f = float(np.mean(diff2)), float(np.mean(floor2))
    return float(np.sqrt(max(d - f, 0.0))), float(np.sqrt(f))


def _angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b [rad] for angles of period pi, wrapped to [-pi/2, pi/2)."""
    return np.mod(a - b + 0.5 * np.pi, np.pi) - 0.5 * np.pi


def region_quality(test: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray, mask: np.ndarray) -> dict:
    """The error figures of the Stokes image ``test`` against the reference halves ``ref_a`` and
    ``ref_b`` over the pixels of ``mask`` (module docstring). Raises ValueError for shapes that do
    not match, an empty region or a reference whose region mean S0 is not positive."""
    test, ref_a, ref_b = (np.asarray(x, float) for x in (test, ref_a, ref_b))
    mask = np.asarray(mask, bool)
    if not (test.shape == ref_a.shape == ref_b.shape) or test.shape[:-1] != mask.shape or test.shape[-1] < 3:
        raise ValueError(f"shapes {test.shape}, {ref_a.shape}, {ref_b.shape} and mask {mask.shape} do not match "
                         "(Stokes images (..., >= 3) and a mask of their pixels)")
    if not mask.any():
        raise ValueError("the region holds no pixel")
    ref = 0.5 * (ref_a + ref_b)
    t, r, a, b = (x[mask] for x in (test, ref, ref_a, ref_b))
    mean_r = float(r[:, 0].mean())
    if not (np.isfinite(mean_r) and mean_r > 0):
        raise ValueError(f"the reference's mean S0 over the region is {mean_r:g}, not positive")
    out = {"pixels": int(mask.sum())}
    s0, floor = _msd_minus_floor((t[:, 0] - r[:, 0]) ** 2, (a[:, 0] - b[:, 0]) ** 2 / 4)
    out["s0_rel_rmse"], out["s0_ref_floor"] = s0 / mean_r, floor / mean_r
    out["s0_bias"] = float(t[:, 0].mean()) / mean_r - 1.0
    dt, dr_, da, db = (polar.dolp(x) for x in (t, r, a, b))
    out["dop_rmse"], out["dop_ref_floor"] = _msd_minus_floor((dt - dr_) ** 2, (da - db) ** 2 / 4)
    out["dop_bias"] = float(dt.mean() - dr_.mean())
    pol = dr_ >= AOP_MIN_DOP
    out["aop_pixels"] = int(pol.sum())
    if pol.any():
        at, ar, aa, ab = (polar.aolp(x)[pol] for x in (t, r, a, b))
        e, f = _msd_minus_floor(_angle_diff(at, ar) ** 2, _angle_diff(aa, ab) ** 2 / 4)
        out["aop_rmse_deg"], out["aop_ref_floor_deg"] = float(np.degrees(e)), float(np.degrees(f))
        out["aop_bias_deg"] = float(np.degrees(_angle_diff(at, ar).mean()))
    else:
        out["aop_rmse_deg"] = out["aop_ref_floor_deg"] = out["aop_bias_deg"] = None
    return out


def sensor_relative_noise(noise, value: float = 0.5) -> float:
    """The camera's own relative noise (shot, read, dark and quantization) at image ``value`` [0, 1]
    of its full scale: ``noise`` a :class:`simscatter.camera.SensorNoise` (mid grey: ~0.014 for
    the default rig's 10,500 e- full well)."""
    mean, var = noise.expected(np.asarray(float(value)))
    return float(np.sqrt(var) / mean)
