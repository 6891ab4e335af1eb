"""The scene's medium: an emulsion dose in ml -> spectral coefficients for the renderer.

Optics come from :mod:`simscatter.optics` (stock, dilution into the tank's water, water absorption,
Mie/Michels scattering, nephelometer NTU). This module only picks the scene's stock, volume and
concentration scale (calibrated from a turbidity CSV when the scene names one) and samples the
coefficients on the renderer's wavelength grid. Units: 1/m, nm, ml; the scene is in metres.
"""
from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import optics
from .config import SceneSpec, SpecError
from .optics.phase_table import PhaseTable

#: Mitsuba's spectral range [nm]. The optics tables start at 380 nm; shorter wavelengths reuse the
#: 380 nm values (CIE weights there are < 0.01% of the peak).
RENDER_RANGE_NM = (360.0, 830.0)
OPTICS_MIN_NM = 380.0


def render_wavelengths_nm(step_nm: float = 10.0) -> np.ndarray:
    """The medium's spectral grid: 360 nm to <= 830 nm in ``step_nm`` steps."""
    return np.arange(RENDER_RANGE_NM[0], RENDER_RANGE_NM[1] + 1e-9, step_nm)


RENDER_WAVELENGTH_NM = render_wavelengths_nm()
PHASE_REFERENCE_NM = 550.0


@dataclass(frozen=True)
class MediumCoefficients:
    dose_ml: float
    stock: str
    volume_fraction: float
    ntu: float
    concentration_scale: float
    wavelength_nm: tuple       # render_wavelengths_nm(scene's wavelength_step_nm)
    sigma_s_per_m: tuple
    sigma_a_per_m: tuple
    g: tuple
    phase_g: float             # g at 550 nm, for the (scalar) Henyey-Greenstein phase function
    phase_model: str = "hg"    # "mie" (full scattering matrix, phase_table) or "hg" (unpolarized)
    phase_key: tuple = field(default=(), repr=False, compare=False)  # arguments of the Mie table
    #: sigma_s + sigma_a as the optics computed it (:class:`simscatter.optics.MediumOptics`), the one
    #: place it is derived; left out of the sidecar's field list (its summary has it at 450/550/650 nm)
    sigma_t_per_m: tuple = field(default=(), repr=False)

    @property
    def phase_table(self) -> PhaseTable | None:
        """The Mie scattering matrix on the render grid (computed on first use, cached); None for
        clear water or the hg model."""
        return _phase_table(*self.phase_key) if self.phase_key else None

    @property
    def albedo(self) -> np.ndarray:
        st = np.asarray(self.sigma_t_per_m)
        return np.divide(np.asarray(self.sigma_s_per_m), st, out=np.zeros_like(st), where=st > 0)

    def at(self, name: str, wavelength_nm: float) -> float:
        return float(np.interp(wavelength_nm, self.wavelength_nm, np.asarray(getattr(self, name))))

    def to_dict(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("phase_key", "sigma_t_per_m")}
        for k in ("wavelength_nm", "sigma_s_per_m", "sigma_a_per_m", "g"):
            d[k] = list(d[k])
        t = self.phase_table
        d["phase"] = {"model": self.phase_model, "polarizing": self.phase_model == "mie",
                      "mu_nodes": int(t.mu.size) if t is not None else 0,
                      "dop_single_scatter_90deg": ({f"{w:g}_nm": float(np.interp(w, t.wavelength_nm,
                                                                                  t.single_scatter_dolp(0.0)[:, 0]))
                                                    for w in (450.0, 550.0, 650.0)} if t is not None else {})}
        d["summary"] = {f"{w:g}_nm": {k: self.at(k, w) for k in ("sigma_s_per_m", "sigma_a_per_m", "g", "sigma_t_per_m")}
                        for w in (450.0, 550.0, 650.0)}
        return d


def _bad(exc: ValueError) -> SpecError:
    return SpecError(str(exc))


def stock_for(spec: SceneSpec, name: str | None = None):
    """The scene's stock (or ``name``): a built-in name or a stock TOML (relative to the scene)."""
    name = name or spec.medium.stock
    if name.endswith(".toml"):
        p = Path(name)
        if not p.is_absolute() and spec.source:
            p = Path(spec.source).parent / p
        if not p.is_file():
            raise SpecError(f"stock file not found: {p}")
        try:
            return optics.load_stock(p)
        except ValueError as exc:
            raise _bad(exc) from None
    try:
        return optics.stock(name)
    except ValueError as exc:
        raise _bad(exc) from None


def curve_path(spec: SceneSpec) -> Path | None:
    c = spec.medium.turbidity_curve
    if c == "model":
        return None
    p = Path(c)
    if not p.is_absolute() and spec.source:
        p = Path(spec.source).parent / p
    return p


@functools.lru_cache(maxsize=32)
def _calibrated(stock, water_ml: float, path: str):
    try:
        doses, ntus = optics.load_ntu_csv(path)
        with np.errstate(all="ignore"):  # absurd values overflow in the fit; its range check refuses them
            return optics.calibrate(stock, water_ml, doses, ntus)
    except OSError as exc:
        raise SpecError(f"turbidity curve {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise SpecError(f"turbidity curve {path}: {exc}") from None


def calibration(spec: SceneSpec, stock=None):
    """(concentration_scale, base_ntu, CalibrationResult or None) for the scene."""
    stock = stock or stock_for(spec)
    p = curve_path(spec)
    if p is None:
        return spec.medium.concentration_scale, 0.0, None
    if not p.is_file():
        raise SpecError(f"turbidity curve not found: {p}")
    res = _calibrated(stock, spec.water_volume_ml, str(p))
    return res.concentration_scale, res.base_ntu, res


def check_dose(spec: SceneSpec, dose_ml: float) -> float:
    """``dose_ml`` as a float if the scene's tank can take it (finite, 0 to the water volume [ml]),
    else SpecError: the optics' own check (:func:`simscatter.optics.check_volumes`), early."""
    try:
        return optics.check_volumes(dose_ml, spec.water_volume_ml)[0]
    except ValueError as exc:
        raise _bad(exc) from None


def coefficients(spec: SceneSpec, dose_ml: float, stock=None, scale: float | None = None,
                 base_ntu: float | None = None) -> MediumCoefficients:
    """The medium of ``dose_ml`` [ml] of the scene's stock (or ``stock``) in its tank, on the render's
    wavelength grid. ``scale`` and ``base_ntu`` override the scene's calibration. A dose the tank
    cannot take is a SpecError (from the optics' check)."""
    stock = stock or stock_for(spec)
    if scale is None:
        scale, base, _ = calibration(spec, stock)
        base_ntu = base if base_ntu is None else base_ntu
    water = spec.water_volume_ml
    grid = render_wavelengths_nm(spec.medium.wavelength_step_nm)
    wl = np.maximum(grid, OPTICS_MIN_NM)
    try:
        mo = optics.medium_optics(stock, float(dose_ml), water, wl, np.array([0.0, 90.0, 180.0]), scale)
        turb = optics.ntu(stock, float(dose_ml), water, scale, base_ntu or 0.0)
    except ValueError as exc:
        raise _bad(exc) from None
    g = np.nan_to_num(np.asarray(mo.g, float)) if dose_ml > 0 else np.zeros(len(wl))
    model = spec.medium.phase
    key = ((stock, float(dose_ml), float(water), float(scale), tuple(grid.tolist()), spec.medium.phase_mu_nodes)
           if model == "mie" and dose_ml > 0 else ())
    return MediumCoefficients(
        dose_ml=float(dose_ml), stock=mo.stock_name, volume_fraction=float(mo.volume_fraction),
        ntu=float(turb), concentration_scale=float(scale), wavelength_nm=tuple(grid.tolist()),
        sigma_s_per_m=tuple(np.asarray(mo.sigma_s_per_m, float).tolist()),
        sigma_a_per_m=tuple(np.asarray(mo.sigma_a_per_m, float).tolist()), g=tuple(g.tolist()),
        sigma_t_per_m=tuple(np.asarray(mo.sigma_t_per_m, float).tolist()),
        phase_g=float(np.clip(np.interp(PHASE_REFERENCE_NM, grid, g), -0.99, 0.99)),
        phase_model=model, phase_key=key)


def phase_groups(spec: SceneSpec, doses_ml) -> list[list[float]]:
    """The turbid doses [ml] grouped by the phase matrix they scatter with: the emulsion's
    normalised Mie matrix depends on the dose only through the host index (water plus the stock's
    ``host_index_offset`` times its fraction, rounded to 1e-5: :func:`simscatter.optics.emulsion.
    host_index`), so with a zero offset (the Intralipid stocks) every dose is in one group, and a
    milk's doses split where the rounded index changes. Doses of one group render exactly from
    one set of paths (``simscatter_tank``'s dose series); clean water (0 ml) has no phase matrix
    and groups with any of them. Order kept within and between groups."""
    from .optics.emulsion import host_index
    stock = stock_for(spec)
    water = spec.water_volume_ml
    wl = np.maximum(render_wavelengths_nm(spec.medium.wavelength_step_nm), OPTICS_MIN_NM)
    groups: dict[bytes, list[float]] = {}
    for d in doses_ml:
        d = check_dose(spec, d)
        if d <= 0:
            continue
        key = host_index(stock, d / (d + water), wl).tobytes()
        groups.setdefault(key, []).append(d)
    return list(groups.values())


def dose_for_ntu(spec: SceneSpec, ntu: float) -> float:
    """The emulsion dose [ml] at which the scene's turbidity curve reads ``ntu`` (inverse of
    :func:`coefficients`' NTU, which increases with the dose)."""
    from scipy.optimize import brentq
    stock = stock_for(spec)
    scale, base, _ = calibration(spec, stock)
    water = spec.water_volume_ml

    def excess(d):
        return optics.ntu(stock, d, water, scale, base or 0.0) - ntu
    if not np.isfinite(ntu) or excess(0.0) > 0:
        raise SpecError(f"{ntu} NTU is below the clean water's {excess(0.0) + ntu:.3g} NTU (or not finite)")
    hi = min(60.0, water)
    while excess(hi) < 0:
        if hi >= water:  # the whole tank's volume of stock
            raise SpecError(f"{ntu} NTU is out of reach of the scene's stock (it reads "
                            f"{excess(water) + ntu:.4g} NTU at {water:g} ml, the tank's water volume)")
        hi = min(2.0 * hi, water)
    return float(brentq(excess, 0.0, hi, xtol=1e-9, rtol=1e-12))


@functools.lru_cache(maxsize=16)
def _phase_table(stock, dose_ml: float, water_ml: float, scale: float, grid_nm: tuple, n_mu: int) -> PhaseTable:
    """The emulsion's Mie matrix at this dose on the render grid (rows < 380 nm reuse 380 nm)."""
    grid = np.asarray(grid_nm)
    angles = np.degrees(np.arccos(np.linspace(1.0, -1.0, n_mu)))  # increasing angle = the mu grid
    angles[0], angles[-1] = 0.0, 180.0
    mo = optics.medium_optics(stock, dose_ml, water_ml, np.maximum(grid, OPTICS_MIN_NM), angles, scale)
    return PhaseTable.from_optics(mo, n_mu, wavelength_nm=grid)
