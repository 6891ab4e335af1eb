"""The diluted medium: a dose in ml of a stock -> sigma_s(lambda), sigma_a(lambda), Mueller tables.

Units: wavelength [nm], sizes [um], volumes [ml], coefficients [1/m], angles [deg].

Stocks and their catalogue: :mod:`.stocks`; index models: :mod:`.index`; stock files: :mod:`.stock_file`
(their names are re-exported here).

Dilution: a dose ``dose_ml`` of stock mixed into ``water_volume_ml`` of water makes a medium whose
stock fraction is f = dose / (dose + water) (volumes assumed additive) and whose particle volume
fraction is phi = f * concentration_scale * phi_stock. Scattering is taken in the independent
(single-particle) limit, so coefficients are linear in phi; the host index of the mixture is
n_water + f * host_index_offset (rounded to 1e-5). Water absorption (Pope & Fry 1997; Segelstein
1981, see :mod:`.water`) is added with weight (1 - phi); particles add their Mie absorption (zero
for the built-in stocks, whose indices are real: "absorption of diluted emulsions is essentially
water's", Michels et al. 2008).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import mie as _mie
from .index import CauchyIndex, ConstantIndex, TableIndex, finite  # noqa: F401 (re-exported)
from .stock_file import load_stock  # noqa: F401 (re-exported)
from .stocks import (  # noqa: F401 (re-exported)
    STOCK_NAMES,
    Component,
    MichelsFit,
    Stock,
    builtin_stocks,
    resolve_stock,
    stock,
)
from .water import absorption_PopeFry1997_Segelstein1981, check_wavelength_nm, refractive_index_DaimonMasumura2007

__all__ = [
    "ConstantIndex",
    "CauchyIndex",
    "TableIndex",
    "Component",
    "MichelsFit",
    "Stock",
    "MediumOptics",
    "STOCK_NAMES",
    "stock",
    "load_stock",
    "medium_optics",
    "stock_optics",
    "stock_fraction",
    "check_volumes",
    "DEFAULT_ANGLE_DEG",
]

#: Default scattering-angle grid [deg]: 0..180 in 1 deg steps (181 angles).
DEFAULT_ANGLE_DEG = np.arange(181.0)
DEFAULT_ANGLE_DEG.setflags(write=False)


# ----------------------------------------------------------------------------------------------
# The medium


@dataclass(frozen=True, eq=False)
class MediumOptics:
    """Optical properties of the diluted medium on a wavelength x angle grid.

    Units: ``wavelength_nm`` [nm]; coefficients ``sigma_s_per_m``, ``sigma_a_per_m`` (water's own
    absorption included; ``sigma_a_water_per_m`` is that part), ``sigma_t_per_m`` [1/m];
    ``albedo`` = sigma_s / sigma_t [-]; ``g`` [-]: asymmetry parameter of the tabulated phase matrix
    (Mie; ``g_fit`` is the stock's empirical g where it has a fit, else equal to ``g``);
    ``angle_deg`` [deg]; ``s11, s12, s33, s34`` shape (n_wavelength, n_angle) [1/sr].

    Normalisation: s_ij = (ensemble Mueller element) / (k^2 C_sca), so s11 is the phase function,
    2 pi integral_0^pi s11(theta) sin(theta) dtheta = 1 exactly per wavelength, and s12/s11 etc.
    are the normalised Mueller ratios (Bohren & Huffman 1983 sign convention; single-scattering
    degree of polarization of unpolarised light = -s12/s11). On a finite grid the trapezoid
    integral (:meth:`phase_integral`) differs from 1 by the discretisation error.

    ``route``: "fit" where sigma_s is the stock's empirical fit (Intralipid), "mie" otherwise.
    ``stock_fraction`` = dose / (dose + water); ``volume_fraction`` = particle volume fraction of
    the diluted medium (includes ``concentration_scale``). All arrays are read-only.
    """

    stock_name: str
    dose_ml: float | None
    water_volume_ml: float | None
    concentration_scale: float
    stock_fraction: float
    volume_fraction: float
    route: str
    wavelength_nm: np.ndarray
    angle_deg: np.ndarray
    sigma_s_per_m: np.ndarray
    sigma_a_per_m: np.ndarray
    sigma_a_water_per_m: np.ndarray
    sigma_t_per_m: np.ndarray
    albedo: np.ndarray
    g: np.ndarray
    g_fit: np.ndarray
    n_host: np.ndarray
    s11: np.ndarray = field(repr=False)
    s12: np.ndarray = field(repr=False)
    s33: np.ndarray = field(repr=False)
    s34: np.ndarray = field(repr=False)

    def _interp(self, arr: np.ndarray, wavelength_nm) -> np.ndarray:
        wl = np.atleast_1d(np.asarray(wavelength_nm, dtype=float))
        lo, hi = self.wavelength_nm[0], self.wavelength_nm[-1]
        if not np.all(np.isfinite(wl)) or np.any((wl < lo - 1e-9) | (wl > hi + 1e-9)):
            raise ValueError(f"wavelength_nm = {wl.tolist()} outside this table's range [{lo:g}, {hi:g}] nm")
        if self.wavelength_nm.size == 1:
            return np.full(wl.shape, arr[0])
        return np.interp(wl, self.wavelength_nm, arr)

    def single_scatter_dolp(self, angle_deg=90.0, wavelength_nm=None) -> np.ndarray:
        """Single-scattering degree of linear polarization -s12/s11 of unpolarised light.

        Interpolated linearly in angle [deg]; shape (n_wavelength, n_angle) or, with
        ``wavelength_nm``, at those wavelengths (linear interpolation in wavelength).
        """
        ang = np.atleast_1d(np.asarray(angle_deg, dtype=float))
        p = -self.s12 / self.s11
        out = np.stack([np.interp(ang, self.angle_deg, row) for row in p])
        if wavelength_nm is None:
            return out
        return np.stack([self._interp(out[:, j], wavelength_nm) for j in range(ang.size)], axis=-1)

    def optical_depth(self, path_length_m: float) -> np.ndarray:
        """sigma_t * L [-] per wavelength for a path of ``path_length_m`` metres (Beer-Lambert)."""
        L = finite("path_length_m", path_length_m, 0.0)
        return self.sigma_t_per_m * L

    def transmittance(self, path_length_m: float) -> np.ndarray:
        """Beer-Lambert direct transmittance exp(-sigma_t L) per wavelength."""
        return np.exp(-self.optical_depth(path_length_m))

    def phase_integral(self) -> np.ndarray:
        """Trapezoid 2 pi integral s11 sin(theta) dtheta on this grid (1 up to grid error)."""
        return _mie.phase_integral(self.angle_deg, self.s11)

    def summary(self, wavelengths_nm=(450.0, 550.0, 650.0)) -> dict:
        """Coefficients at a few wavelengths (linear interpolation), JSON-ready."""
        wl = np.asarray(wavelengths_nm, dtype=float)
        out = {"wavelength_nm": wl.tolist()}
        for name in ("sigma_s_per_m", "sigma_a_per_m", "sigma_t_per_m", "albedo", "g"):
            out[name] = self._interp(getattr(self, name), wl).tolist()
        return out

    def to_dict(self, wavelengths_nm=(450.0, 550.0, 650.0)) -> dict:
        """Scalars plus :meth:`summary` - what a sidecar JSON records."""
        return {
            "stock": self.stock_name, "dose_ml": self.dose_ml, "water_volume_ml": self.water_volume_ml,
            "concentration_scale": self.concentration_scale, "stock_fraction": self.stock_fraction,
            "volume_fraction": self.volume_fraction, "route": self.route,
            **self.summary(wavelengths_nm),
        }


def check_volumes(dose_ml, water_volume_ml) -> tuple[float, float]:
    """(dose, water) [ml] as floats; ValueError unless water > 0 and 0 <= dose <= water, both finite."""
    try:
        dose = float(dose_ml)
        water = float(water_volume_ml)
    except (TypeError, ValueError):
        raise ValueError(f"dose_ml = {dose_ml!r} and water_volume_ml = {water_volume_ml!r} must be numbers") from None
    if not (math.isfinite(water) and water > 0):
        raise ValueError(f"water_volume_ml = {water_volume_ml!r} must be finite and > 0 ml")
    if not (math.isfinite(dose) and 0.0 <= dose <= water):
        raise ValueError(f"dose_ml = {dose_ml!r} outside the allowed range [0, water_volume_ml = {water:g}] ml")
    return dose, water


def stock_fraction(dose_ml: float, water_volume_ml: float) -> float:
    """Volume fraction of stock in the mixture, dose / (dose + water) [-] (additive volumes)."""
    dose, water = check_volumes(dose_ml, water_volume_ml)
    return dose / (dose + water)


def check_scale(concentration_scale) -> float:
    """A stock concentration scale [-] in [0, 1e3] as a float, else ValueError."""
    return finite("concentration_scale", concentration_scale, 0.0, 1e3)


def _check_angles(angle_deg) -> np.ndarray:
    if angle_deg is None:
        return DEFAULT_ANGLE_DEG
    ang = np.atleast_1d(np.asarray(angle_deg, dtype=float))
    if ang.ndim != 1 or ang.size == 0 or not np.all(np.isfinite(ang)) or np.any((ang < 0) | (ang > 180)):
        raise ValueError(f"angle_deg must be a non-empty 1-D array inside [0, 180] deg; got {ang[:5].tolist()}")
    if ang.size > 1 and not np.all(np.diff(ang) > 0):
        raise ValueError("angle_deg must be strictly increasing")
    return ang


def host_index(stk: Stock, f_stock: float, wl: np.ndarray) -> np.ndarray:
    """The particles' host medium: water (Daimon & Masumura 2007) plus the stock's
    ``host_index_offset`` times its volume fraction ``f_stock`` in the tank, rounded to 1e-5. The
    only dose-dependent input of the normalised scattering matrix: doses whose host index rounds to
    the same values share one phase matrix exactly."""
    return np.round(refractive_index_DaimonMasumura2007(wl) + f_stock * stk.host_index_offset, 5)


def _compute(stk: Stock, f_stock: float, wl: np.ndarray, ang: np.ndarray, scale: float, route: str,
             n_quad: int | None, water: bool) -> dict:
    if route not in ("auto", "fit", "mie"):
        raise ValueError(f"route = {route!r}, expected 'auto', 'fit' or 'mie'")
    if route == "fit" and stk.fit is None:
        raise ValueError(f"route = 'fit' but stock {stk.name!r} has no empirical fit; use 'mie' or 'auto'")
    use_fit = stk.fit is not None and route in ("auto", "fit")
    nq = stk.n_quad if n_quad is None else int(n_quad)
    n_host = host_index(stk, f_stock, wl)
    dilution = f_stock * scale  # multiplies every per-stock quantity
    sig_s_mie = np.zeros(wl.size)
    sig_a_part = np.zeros(wl.size)
    gw = np.zeros(wl.size)
    S = {k: np.zeros((wl.size, ang.size)) for k in ("s11", "s12", "s33", "s34")}
    weight_tot = np.zeros(wl.size)
    for comp in stk.components:
        r = _mie.polydisperse_mie(comp.index.complex(wl), n_host, comp.distribution, wl, ang, nq)
        w = comp.volume_fraction * r.sigma_s_per_m  # stock-level scattering of this component
        weight_tot += w
        gw += w * r.g
        for k in S:
            S[k] += w[:, None] * getattr(r, k)
        sig_s_mie += dilution * w
        sig_a_part += dilution * comp.volume_fraction * r.sigma_a_per_m
    safe = np.where(weight_tot > 0, weight_tot, 1.0)
    g = gw / safe
    for k in S:
        S[k] /= safe[:, None]
    if use_fit:
        sig_s = dilution * stk.fit.sigma_s_per_m(wl)
        g_fit = stk.fit.g(wl)
        sig_a_part = np.zeros(wl.size)  # Michels et al. 2008: absorption of the diluted emulsion is water's
    else:
        sig_s = sig_s_mie
        g_fit = g.copy()
    phi = dilution * stk.volume_fraction
    sig_a_w = absorption_PopeFry1997_Segelstein1981(wl) * (1.0 - phi) if water else np.zeros(wl.size)
    sig_a = sig_a_w + sig_a_part
    sig_t = sig_s + sig_a
    albedo = np.divide(sig_s, sig_t, out=np.zeros_like(sig_s), where=sig_t > 0)
    out = dict(route="fit" if use_fit else "mie", volume_fraction=float(phi), wavelength_nm=wl.copy(),
               angle_deg=np.array(ang, dtype=float), sigma_s_per_m=sig_s, sigma_a_per_m=sig_a,
               sigma_a_water_per_m=sig_a_w, sigma_t_per_m=sig_t, albedo=albedo, g=g, g_fit=g_fit,
               n_host=n_host, **S)
    for k, v in out.items():
        if isinstance(v, np.ndarray):
            if not np.all(np.isfinite(v)):  # pragma: no cover - guarded above
                raise ValueError(f"non-finite {k} for stock {stk.name!r}")
            v.setflags(write=False)
    return out


def medium_optics(stock: Stock | str, dose_ml: float, water_volume_ml: float, wavelength_nm,
                  angle_deg=None, concentration_scale: float = 1.0, *, route: str = "auto",
                  n_quad: int | None = None) -> MediumOptics:
    """Optics of ``dose_ml`` [ml] of ``stock`` (a Stock or built-in name) in ``water_volume_ml`` [ml] of water.

    ``wavelength_nm`` [nm]: 1-D grid inside [380, 900] nm (any spacing; must cover what the
    renderer needs, e.g. 400-700 nm). ``angle_deg`` [deg]: increasing grid in [0, 180]
    (default 0..180 step 1). ``concentration_scale`` [-]: multiplies the stock's particle
    concentration (calibrated from NTU with :func:`simscatter.optics.calibrate`). ``route``:
    "auto" (the stock's empirical fit if it has one, else Mie), "fit" or "mie". ``n_quad``:
    size-distribution quadrature nodes (default the stock's, 48).

    Dose 0 gives pure water: sigma_s = 0, sigma_a = water's absorption, albedo 0; the Mueller tables
    are still those of the stock's particles (finite, normalised). The model is single-particle
    (independent) scattering, linear in the dose in the dilute limit; see the module docstring and
    :class:`MediumOptics` for units and normalisation. Raises ValueError for a negative dose, a
    dose above the water volume, NaN/inf, or wavelengths/angles outside their ranges.
    """
    stock = resolve_stock(stock)
    dose, water = check_volumes(dose_ml, water_volume_ml)
    scale = check_scale(concentration_scale)
    wl = check_wavelength_nm(wavelength_nm)
    ang = _check_angles(angle_deg)
    f = dose / (dose + water)
    res = _compute(stock, f, wl, ang, scale, route, n_quad, water=True)
    return MediumOptics(stock_name=stock.name, dose_ml=dose, water_volume_ml=water, concentration_scale=scale,
                        stock_fraction=f, **res)


def stock_optics(stock: Stock | str, wavelength_nm, angle_deg=None, *, route: str = "auto",
                 n_quad: int | None = None) -> MediumOptics:
    """Optics of the undiluted stock itself (particles only, no water absorption) [1/m].

    For checking a stock against its references (e.g. Michels et al. 2008 mu_s, Frisvad et al.
    2007); the host index is the stock's own (water + ``host_index_offset``).
    """
    stock = resolve_stock(stock)
    wl = check_wavelength_nm(wavelength_nm)
    ang = _check_angles(angle_deg)
    res = _compute(stock, 1.0, wl, ang, 1.0, route, n_quad, water=False)
    return MediumOptics(stock_name=stock.name, dose_ml=None, water_volume_ml=None, concentration_scale=1.0,
                        stock_fraction=1.0, **res)
