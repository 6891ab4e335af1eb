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
- ``i<t>_rel_rmse``, ``i<t>_mean`` (t = 0, 45, 90, 135): the same for each ideal analyzer image I_t =
  (S0 + S1 cos 2t + S2 sin 2t) / 2, S1 and S2 included, and the reference's mean of it: what one
  image of the four holds, against that image's own camera noise;
- ``dop_rmse``: the same for the degree of linear polarization (absolute, no unit);
- ``aop_rmse_deg``: the same for the angle of linear polarization [deg], over the pixels whose
  reference DoP is at least ``AOP_MIN_DOP`` (elsewhere the angle is not defined by the light), when
  there are at least ``AOP_MIN_PIXELS`` of them (else None: a handful of pixels says nothing);
- ``s0_bias``, ``dop_bias``: the region means' differences (S0 relative); ``aop_bias_deg``: the
  angle of the test's mean linear Stokes vector (S1, S2) over those pixels minus the reference's.
  Linear in the Stokes vector, so an unbiased render has none, however noisy (the mean of
  per-pixel angle differences is not: noise scatters a weakly polarized pixel's angle);
- ``*_ref_floor``: the reference's own contribution that was subtracted (its standard deviation),
  so that a figure far below its floor reads as "not resolved by this reference".
"""
from __future__ import annotations

from functools import cache

import numpy as np

from . import polar
from ._paths import recorded

#: the reference DoP below which the AoP error is not counted [-]
AOP_MIN_DOP = 0.05
#: the fewest such pixels for which AoP figures are given
AOP_MIN_PIXELS = 100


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
    for k, angle in enumerate(polar.ANGLES_DEG):
        it, ir, ia, ib = (polar.four_angles(x)[:, k] for x in (t, r, a, b))
        mean_i = float(ir.mean())
        e, _ = _msd_minus_floor((it - ir) ** 2, (ia - ib) ** 2 / 4)
        out[f"i{angle}_rel_rmse"], out[f"i{angle}_mean"] = e / max(mean_i, 1e-30), mean_i
    dt, dr_, da, db = (polar.dolp(x) for x in (t, r, a, b))
    out["dop_rmse"], out["dop_ref_floor"] = _msd_minus_floor((dt - dr_) ** 2, (da - db) ** 2 / 4)
    out["dop_bias"] = float(dt.mean() - dr_.mean())
    pol = dr_ >= AOP_MIN_DOP
    out["aop_pixels"] = int(pol.sum())
    if pol.sum() >= AOP_MIN_PIXELS:
        at, ar, aa, ab = (polar.aolp(x)[pol] for x in (t, r, a, b))
        e, f = _msd_minus_floor(_angle_diff(at, ar) ** 2, _angle_diff(aa, ab) ** 2 / 4)
        out["aop_rmse_deg"], out["aop_ref_floor_deg"] = float(np.degrees(e)), float(np.degrees(f))
        mt, mr = polar.aolp(t[pol].mean(axis=0)), polar.aolp(r[pol].mean(axis=0))
        out["aop_bias_deg"] = float(np.degrees(_angle_diff(mt, mr)))
    else:
        out["aop_rmse_deg"] = out["aop_ref_floor_deg"] = out["aop_bias_deg"] = None
    return out


def sensor_relative_noise(noise, value: float = 0.5) -> float:
    """The camera's own relative noise (shot, read, dark and quantization) at image ``value`` [0, 1]
    of its full scale: ``noise`` a :class:`simscatter.camera.SensorNoise` (mid grey: ~0.014 for
    the default rig's 10,500 e- full well)."""
    mean, var = noise.expected(np.asarray(float(value)))
    return float(np.sqrt(var) / mean)


#: the quality benchmark's record (``python -m simscatter.bench --quality --record``)
RECORD_FILE = "quality.json"


@cache
def measured() -> dict | None:
    """The quality benchmark's record, None if it was never recorded."""
    return recorded(RECORD_FILE)


def preset_entry(spec) -> dict:
    """The sidecar's ``quality``: the preset, the keys the scene set over it, and the errors the
    quality benchmark measured for the preset (None when a key overrides it, or for "custom")."""
    name = spec.render.quality
    over = spec.preset_overrides()
    rec = measured()
    m = None
    if name != "custom" and not over and rec is not None:
        m = rec.get("presets", {}).get(name)
        if m is not None:
            m = dict(m, measured_on=rec.get("date"), against="the converged reference windows of "
                     "simscatter/reference.py (worst window and dose; docs/quality.md)")
    return {"preset": name, "overridden": over, "measured": m}


def preset_line(name: str, worst: dict, minutes: float, errors: bool = False, frame: str = "full-size") -> str:
    """The benchmark's one line per preset (worst window and dose); ``errors``: add the standard
    errors of the four figures over the test seeds; ``frame``: the capture's size (the preview's own)."""
    line = (f"quality {name}: S0 error object {worst['s0_object_x_sensor']:.2f}x sensor, backdrop "
            f"{worst['s0_backdrop_x_sensor']:.2f}x sensor, DoP error {worst['dop_rmse']:.3f}, AoP bias "
            f"{worst['aop_bias_deg']:.1f} deg, {minutes:.2f} min per {frame} capture")
    if errors:
        se = [worst.get(k + "_se") for k in ("s0_object_x_sensor", "s0_backdrop_x_sensor", "dop_rmse", "aop_bias_deg")]
        fmt = ("{:.2f}x", "{:.2f}x", "{:.3f}", "{:.1f} deg")
        line += " (standard errors " + ", ".join("-" if v is None else f.format(v) for f, v in zip(fmt, se)) + ")"
    return line


def describe(entry: dict) -> str:
    """A sidecar's ``quality`` entry in one line: the preset's measured errors, or why there are none."""
    name, m = entry["preset"], entry.get("measured")
    if m is not None:
        return preset_line(name, m["worst"], m["minutes_per_full_size_capture"], frame=m.get("frame", "full-size")) + \
            f" (measured {m.get('measured_on', '?')} against converged references; docs/quality.md)"
    if name == "custom":
        return "quality custom: not measured (render.quality = \"custom\"; docs/quality.md has the table)"
    if entry.get("overridden"):
        keys = ", ".join(f"{k} = {v}" for k, v in entry["overridden"].items())
        return f"quality {name}, with {keys} set over it: not measured at this setting (docs/quality.md has the table)"
    return f"quality {name}: no measurement recorded (python -m simscatter.bench --quality --record)"
