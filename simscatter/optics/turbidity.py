"""Turbidity: a nephelometer model (NTU), calibration of a stock against measured NTU, the default curve.

Nephelometer model (ISO 7027 geometry)
-------------------------------------
ISO 7027-1:2016 specifies a nephelometer with 860 nm illumination and detection at 90 +- 2.5 deg
from the beam. The instrument's reading is proportional to the medium's volume scattering function
near 90 deg, referenced to formazin. Here::

    NTU = beta_90(860 nm) / FORMAZIN_BETA90_PER_NTU + base_ntu,
    beta_90 = sigma_s(860) * <s11>_{87.5..92.5 deg}     [1/(m sr)]

where <s11> is the solid-angle average of the normalised phase function over the acceptance cone
(single scattering; valid for the dilute samples of a nephelometer cell).

The formazin reference constant (:data:`FORMAZIN_BETA90_PER_NTU` = 4.2e-3 1/(m sr) per NTU) [Est]
(source tags: docs/scene-file.md, "Units and source tags")
is built from two cited numbers, because NTU are instrument-defined and no absolute beta(90) of
formazin is published in the sources available here:

1. Kirk (1994), *Light and Photosynthesis in Aquatic Ecosystems*, 2nd ed., sec. 4.4: for turbid
   natural waters the scattering coefficient per nephelometric turbidity unit is b / T_n ~ 1 m^-1
   NTU^-1 ("by a convenient coincidence").
2. The phase function of natural-water particles at 90 deg: the Fournier-Forand phase function
   (Fournier & Forand 1994; Mobley, Sundman & Boss 2002, Appl. Opt. 41:1035) with Petzold's
   average-particle backscatter ratio b_b/b = 0.0183 (n = 1.10, slope mu = 3.5835) gives
   p(90 deg) = 4.19e-3 sr^-1.

So 1 NTU ~ beta(90) = 1 m^-1 x 4.19e-3 sr^-1. Its uncertainty is at least a factor of 2 (the
NTU-to-b ratio of natural waters scatters that much); a calibrated ``concentration_scale`` is tied
to this constant, so keep it when comparing runs. Because NTU sees beta(90) only, the ratio of
sigma_s in the visible to NTU depends on the particles: for Intralipid 20% sigma_s(550) / beta(90, 860)
~ 94 sr, for milk ~ 600 sr (both from this module's model: tests/test_optics_turbidity.py).

References
----------
- ISO 7027-1:2016 Water quality - Determination of turbidity - Part 1: Quantitative methods.
- Kirk, J. T. O. (1994). Light and Photosynthesis in Aquatic Ecosystems, 2nd ed., Cambridge UP.
- Fournier, G. R. & Forand, J. L. (1994). Analytic phase function for ocean water. Proc. SPIE 2258.
- Mobley, C. D., Sundman, L. K. & Boss, E. (2002). Phase function effects on oceanic light fields.
  Appl. Opt. 41(6), 1035-1050.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .emulsion import Stock, check_scale, check_volumes, medium_optics, resolve_stock

__all__ = [
    "FORMAZIN_BETA90_PER_NTU",
    "NEPHELOMETER_WAVELENGTH_NM",
    "NEPHELOMETER_HALF_ANGLE_DEG",
    "beta90_per_m_sr",
    "ntu",
    "CalibrationResult",
    "calibrate",
    "load_ntu_csv",
    "TurbidityCurve",
    "default_turbidity_curve",
    "DEFAULT_RIG_STOCK",
    "DEFAULT_RIG_WATER_VOLUME_ML",
    "DEFAULT_RIG_CONCENTRATION_SCALE",
]

#: Formazin reference: volume scattering function at 90 deg per NTU [1/(m sr)] [Est]; see module doc.
FORMAZIN_BETA90_PER_NTU = 4.2e-3
#: ISO 7027 illumination wavelength [nm].
NEPHELOMETER_WAVELENGTH_NM = 860.0
#: ISO 7027 detector acceptance half-angle about 90 deg [deg].
NEPHELOMETER_HALF_ANGLE_DEG = 2.5


def beta90_per_m_sr(stock: Stock, dose_ml: float, water_volume_ml: float, concentration_scale: float = 1.0,
                    *, wavelength_nm: float = NEPHELOMETER_WAVELENGTH_NM,
                    half_angle_deg: float = NEPHELOMETER_HALF_ANGLE_DEG) -> float:
    """Volume scattering function [1/(m sr)] averaged over 90 +- ``half_angle_deg`` at ``wavelength_nm``.

    Solid-angle (sin theta) weighted mean of sigma_s * s11 over the acceptance, 5 angles.
    """
    if not (math.isfinite(half_angle_deg) and 0.0 <= half_angle_deg <= 45.0):
        raise ValueError(f"half_angle_deg = {half_angle_deg} outside [0, 45] deg")
    ang = np.linspace(90.0 - half_angle_deg, 90.0 + half_angle_deg, 5) if half_angle_deg > 0 else np.array([90.0])
    mo = medium_optics(stock, dose_ml, water_volume_ml, np.array([float(wavelength_nm)]), ang, concentration_scale)
    w = np.sin(np.radians(ang))
    p = float(np.sum(mo.s11[0] * w) / np.sum(w))
    return float(mo.sigma_s_per_m[0]) * p


def ntu(stock: Stock, dose_ml: float, water_volume_ml: float, concentration_scale: float = 1.0,
        base_ntu: float = 0.0, *, wavelength_nm: float = NEPHELOMETER_WAVELENGTH_NM,
        half_angle_deg: float = NEPHELOMETER_HALF_ANGLE_DEG) -> float:
    """Nephelometer reading [NTU] of ``dose_ml`` of ``stock`` in ``water_volume_ml`` of water (ISO 7027).

    NTU = beta_90(860 nm) / FORMAZIN_BETA90_PER_NTU + ``base_ntu``, with
    FORMAZIN_BETA90_PER_NTU = 4.2e-3 1/(m sr) per NTU [Est] from Kirk (1994) b/T_n ~ 1 m^-1 NTU^-1
    and the Fournier-Forand (1994) phase function at 90 deg for Petzold-average particles
    (Mobley et al. 2002) - see the module docstring. ``base_ntu``: the base water's own reading.
    Linear in dose at low concentration (through dose/(dose + water)).
    """
    b = _finite_nonneg("base_ntu", base_ntu)
    return beta90_per_m_sr(stock, dose_ml, water_volume_ml, concentration_scale, wavelength_nm=wavelength_nm,
                           half_angle_deg=half_angle_deg) / FORMAZIN_BETA90_PER_NTU + b


def _finite_nonneg(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    if not (math.isfinite(v) and v >= 0):
        raise ValueError(f"{name} = {value!r} must be finite and >= 0")
    return v


# ----------------------------------------------------------------------------------------------
# Calibration


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """Least-squares fit NTU_i = concentration_scale * u_i + base_ntu.

    u_i = :func:`ntu` of dose i at concentration_scale 1 and base 0. ``residuals_ntu`` =
    measured - fitted; ``r_squared`` = 1 - SS_res/SS_tot (1.0 when SS_tot = 0 and the fit is
    exact); ``*_stderr`` from the residual variance (0 when there are no degrees of freedom).
    ``offset_fitted`` False when the offset was held at 0 (``fit_offset=False``, or a negative
    offset not significant at 2 sigma, which is then refitted at 0; see :func:`calibrate`).
    """

    stock_name: str
    water_volume_ml: float
    concentration_scale: float
    base_ntu: float
    scale_stderr: float
    base_stderr: float
    r_squared: float
    offset_fitted: bool
    doses_ml: np.ndarray = field(repr=False)
    ntu_measured: np.ndarray = field(repr=False)
    ntu_fitted: np.ndarray = field(repr=False)
    residuals_ntu: np.ndarray = field(repr=False)

    @property
    def rms_residual_ntu(self) -> float:
        return float(np.sqrt(np.mean(self.residuals_ntu ** 2)))

    def report(self) -> str:
        """Human-readable fit report: parameters, R^2 and the residual per dose."""
        lines = [
            f"calibration of stock {self.stock_name!r} in {self.water_volume_ml:g} ml water "
            f"(formazin reference beta90 = {FORMAZIN_BETA90_PER_NTU:g} 1/(m sr) per NTU)",
            f"  concentration_scale = {self.concentration_scale:.5g} +- {self.scale_stderr:.2g}",
            f"  base_ntu            = {self.base_ntu:.4g} +- {self.base_stderr:.2g}"
            + ("" if self.offset_fitted else " (held at 0)"),
            f"  R^2 = {self.r_squared:.6f}, rms residual = {self.rms_residual_ntu:.4g} NTU, n = {self.doses_ml.size}",
            "  dose_ml   NTU_meas   NTU_fit   residual",
        ]
        for d, m, f, r in zip(self.doses_ml, self.ntu_measured, self.ntu_fitted, self.residuals_ntu):
            lines.append(f"  {d:7.2f} {m:10.4g} {f:9.4g} {r:+10.3g}")
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.report()

    def to_dict(self) -> dict:
        return {"stock": self.stock_name, "water_volume_ml": self.water_volume_ml,
                "concentration_scale": self.concentration_scale, "base_ntu": self.base_ntu,
                "scale_stderr": self.scale_stderr, "base_stderr": self.base_stderr,
                "r_squared": self.r_squared, "offset_fitted": self.offset_fitted,
                "doses_ml": self.doses_ml.tolist(), "ntu_measured": self.ntu_measured.tolist(),
                "ntu_fitted": self.ntu_fitted.tolist(), "residuals_ntu": self.residuals_ntu.tolist()}


def _lstsq(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ coef
    dof = y.size - X.shape[1]
    if dof > 0:
        s2 = float(resid @ resid) / dof
        cov = s2 * np.linalg.inv(X.T @ X)
        se = np.sqrt(np.clip(np.diag(cov), 0, None))
    else:
        se = np.zeros(X.shape[1])
    return coef, se, resid


def calibrate(stock: Stock | str, water_volume_ml: float, doses_ml, ntu_measured, *,
              fit_offset: bool = True) -> CalibrationResult:
    """Fit the stock's ``concentration_scale`` (and a base-water NTU offset) to measured turbidity.

    Linear least squares of NTU_i = scale * u_i + base, u_i the model NTU (:func:`ntu`) of dose i at
    scale 1, base 0 (the model is exactly linear in scale). ``stock``: Stock or built-in name;
    ``water_volume_ml`` [ml]; ``doses_ml`` [ml] and ``ntu_measured`` [NTU]: equal-length arrays.

    Raises ValueError (with the reason) when the input or the fit is not physical: NaN/inf input,
    mismatched lengths, negative NTU, doses outside [0, water volume], fewer points than
    parameters (2 with the offset, 1 without), all doses equal (offset and scale not separable),
    a non-positive fitted scale, or a fitted offset significantly below 0 (more than 2 standard
    errors; a negative offset within 2 s.e. is refitted with the offset held at 0).
    """
    stk = resolve_stock(stock)
    water = float(water_volume_ml)
    d = np.atleast_1d(np.asarray(doses_ml, dtype=float))
    y = np.atleast_1d(np.asarray(ntu_measured, dtype=float))
    if d.ndim != 1 or d.shape != y.shape:
        raise ValueError(f"doses_ml {d.shape} and ntu_measured {y.shape} must be 1-D arrays of equal length")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(y))):
        raise ValueError("doses_ml / ntu_measured contain NaN or inf; refusing to fit")
    if np.any(y < 0):
        raise ValueError(f"ntu_measured = {y[y < 0].tolist()} negative; turbidity cannot be below 0 NTU")
    n_par = 2 if fit_offset else 1
    if d.size < n_par:
        raise ValueError(f"{d.size} calibration point(s) but {n_par} parameter(s) to fit "
                         f"(concentration_scale{' and base_ntu' if fit_offset else ''}): need at least {n_par}")
    for v in d:
        check_volumes(v, water)
    if fit_offset and np.ptp(d) == 0:
        raise ValueError(f"all doses equal ({d[0]:g} ml): scale and offset cannot be separated; "
                         f"add doses or use fit_offset=False")
    u = np.array([ntu(stk, v, water, 1.0, 0.0) for v in d])
    if not np.any(u > 0):
        raise ValueError("every dose is 0 ml: the model turbidity is 0, the concentration scale is undetermined")
    offset_fitted = fit_offset
    if fit_offset:
        coef, se, resid = _lstsq(np.column_stack([u, np.ones_like(u)]), y)
        if coef[1] < 0:
            if coef[1] < -2.0 * se[1]:
                raise ValueError(f"fitted base_ntu = {coef[1]:.4g} NTU (s.e. {se[1]:.2g}) is significantly "
                                 f"negative: not physical; check the zero-dose reading or the doses")
            offset_fitted = False
    if not offset_fitted:
        c1, s1, resid = _lstsq(u[:, None], y)
        coef, se = np.array([c1[0], 0.0]), np.array([s1[0], 0.0])
    if not (coef[0] > 0):
        raise ValueError(f"fitted concentration_scale = {coef[0]:.4g} <= 0: not physical (turbidity must "
                         f"grow with dose); check the data")
    check_scale(coef[0])
    fitted = coef[0] * u + coef[1]
    ss_res = float(resid @ resid)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
    for a in (d, y, fitted, resid):
        a.setflags(write=False)
    return CalibrationResult(stock_name=stk.name, water_volume_ml=water, concentration_scale=float(coef[0]),
                             base_ntu=float(coef[1]), scale_stderr=float(se[0]), base_stderr=float(se[1]),
                             r_squared=float(r2), offset_fitted=offset_fitted, doses_ml=d, ntu_measured=y,
                             ntu_fitted=fitted, residuals_ntu=resid)


def load_ntu_csv(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a ``dose_ml,ntu`` CSV (header row required; '#' comment lines and blank lines skipped).

    Returns (doses_ml, ntu) as float arrays. Raises ValueError naming the file and line for a
    missing file, a wrong header, a row without exactly two fields, a non-numeric or non-finite
    value, a negative dose or NTU, or fewer than one data row.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ValueError(f"NTU file {p} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"NTU file {p} cannot be read as UTF-8 text: {exc}") from None
    rows = [(i + 1, r) for i, r in enumerate(csv.reader(text.splitlines()))
            if r and any(c.strip() for c in r) and not r[0].lstrip().startswith("#")]
    if not rows:
        raise ValueError(f"NTU file {p} is empty; expected a header 'dose_ml,ntu' and data rows")
    line, header = rows[0]
    if [h.strip().lower() for h in header] != ["dose_ml", "ntu"]:
        raise ValueError(f"NTU file {p} line {line}: header {header!r}, expected 'dose_ml,ntu'")
    doses, vals = [], []
    for line, r in rows[1:]:
        if len(r) != 2:
            raise ValueError(f"NTU file {p} line {line}: {len(r)} fields {r!r}, expected 2 (dose_ml,ntu)")
        try:
            dv, nv = float(r[0]), float(r[1])
        except ValueError:
            raise ValueError(f"NTU file {p} line {line}: non-numeric value in {r!r}") from None
        if not (math.isfinite(dv) and math.isfinite(nv)):
            raise ValueError(f"NTU file {p} line {line}: NaN/inf in {r!r}")
        if dv < 0 or nv < 0:
            raise ValueError(f"NTU file {p} line {line}: negative dose or NTU in {r!r}")
        doses.append(dv)
        vals.append(nv)
    if not doses:
        raise ValueError(f"NTU file {p} has a header but no data rows")
    return np.array(doses), np.array(vals)


# ----------------------------------------------------------------------------------------------
# The default rig's curve

#: Default rig stock (the MuS-Polar3D paper names an emulsion, not its brand or strength).
DEFAULT_RIG_STOCK = "intralipid20"
#: Default tank water volume [ml] (an assumption of the foundation's default scene).
DEFAULT_RIG_WATER_VOLUME_ML = 36000.0
#: Concentration scale of the default curve [-], the default scene's (scenes/mus_polar3d.toml):
#: sigma_t(550 nm) = 7.0 1/m at 60 ml in 36 L.
DEFAULT_RIG_CONCENTRATION_SCALE = 0.04


@dataclass(frozen=True, eq=False)
class TurbidityCurve:
    """A rig's dose -> NTU curve and the assumptions it was made with (doses [ml], NTU)."""

    dose_ml: np.ndarray
    ntu: np.ndarray
    stock_name: str
    water_volume_ml: float
    concentration_scale: float
    base_ntu: float
    provenance: str

    def as_pairs(self) -> list[tuple[float, float]]:
        return [(float(d), float(n)) for d, n in zip(self.dose_ml, self.ntu)]

    def to_dict(self) -> dict:
        return {"dose_ml": self.dose_ml.tolist(), "ntu": self.ntu.tolist(), "stock": self.stock_name,
                "water_volume_ml": self.water_volume_ml, "concentration_scale": self.concentration_scale,
                "base_ntu": self.base_ntu, "provenance": self.provenance}


def default_turbidity_curve(water_volume_ml: float = DEFAULT_RIG_WATER_VOLUME_ML,
                            stock_name: str = DEFAULT_RIG_STOCK,
                            concentration_scale: float = DEFAULT_RIG_CONCENTRATION_SCALE,
                            base_ntu: float = 0.0) -> TurbidityCurve:
    """The default rig's (dose_ml, NTU) curve for doses 0, 10, ..., 60 ml - a model, not a measurement.

    How it was chosen: the MuS-Polar3D paper doses 0-60 ml of emulsion in 10 ml steps and reads each
    level with a turbidity meter, but publishes neither the NTU values (only its Fig. 2b), nor the
    emulsion's strength, nor the tank's water volume. The curve is therefore this package's own
    nephelometer model (:func:`ntu`, ISO 7027, formazin constant [Est]) evaluated for:

    - stock ``intralipid20`` (Michels et al. 2008 fit; the paper's emulsion is unknown),
    - ``water_volume_ml`` = 36000 ml (the foundation's default tank; pass yours),
    - ``concentration_scale`` = 0.04, the default scene's. Undiluted Intralipid 20% (sigma_s(550) =
      104.6 mm^-1) at 60 ml in 36 L would give sigma_s(550) = 174 1/m, i.e. optical depth ~17-26 over
      the 0.10-0.15 m camera-object path: objects would vanish, unlike the paper's images where they
      stay visible but degraded. In renders of the default rig (first version, uniform light) the
      vase stayed visible at 60 ml with this scale, and vanished already at 30 ml with a scale giving
      12 1/m at 60 ml. Physically it is equivalent to a ~0.8% fat Intralipid-like stock, or to a 25x
      larger tank.
    - ``base_ntu`` = 0 (pure water; a real tank reads ~0.1-1 NTU before dosing).

    With the defaults the curve is 0, 3.2, 6.4, 9.6, 12.8, 16.0, 19.2 NTU (linear to 0.2%), and
    sigma_t(550 nm) = 0.06, 1.2, 2.4, 3.5, 4.7, 5.9, 7.0 1/m.
    Replace it with measurements via :func:`load_ntu_csv` + :func:`calibrate` when you have them.
    """
    stk = resolve_stock(stock_name)
    water = float(water_volume_ml)
    doses = np.arange(0.0, 61.0, 10.0)
    vals = np.array([ntu(stk, d, water, concentration_scale, base_ntu) for d in doses])
    doses.setflags(write=False)
    vals.setflags(write=False)
    prov = (f"model curve: simscatter.optics.ntu for stock {stk.name}, water {water:g} ml, "
            f"concentration_scale {concentration_scale:g}, base {base_ntu:g} NTU, formazin beta90 "
            f"{FORMAZIN_BETA90_PER_NTU:g} 1/(m sr)/NTU [Est]; the paper's NTU values are unpublished")
    return TurbidityCurve(dose_ml=doses, ntu=vals, stock_name=stk.name, water_volume_ml=water,
                          concentration_scale=float(concentration_scale), base_ntu=float(base_ntu),
                          provenance=prov)
