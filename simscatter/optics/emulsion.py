"""Emulsion stocks and the diluted medium: a dose in ml -> sigma_s(lambda), sigma_a(lambda), Mueller tables.

Units: wavelength [nm], sizes [um], volumes [ml], coefficients [1/m], angles [deg].

A :class:`Stock` is one or more particle :class:`Component` s (size distribution, volume fraction in
the stock, refractive index n - ik as a function of wavelength) in a host whose index is water's
(Daimon & Masumura 2007) plus ``host_index_offset``. A stock may carry an empirical scattering fit
(:class:`MichelsFit`, Michels, Foschum & Kienle 2008) which then replaces the Mie magnitude of
sigma_s (route "fit"); the Mie tables of its size distribution still give the phase matrix.

Dilution: a dose ``dose_ml`` of stock mixed into ``water_volume_ml`` of water makes a medium whose
stock fraction is f = dose / (dose + water) (volumes assumed additive) and whose particle volume
fraction is phi = f * concentration_scale * phi_stock. Scattering is taken in the independent
(single-particle) limit, so coefficients are linear in phi; the host index of the mixture is
n_water + f * host_index_offset (rounded to 1e-5). Water absorption (Pope & Fry 1997; Segelstein
1981, see :mod:`.water`) is added with weight (1 - phi); particles add their Mie absorption (zero
for the built-in stocks, whose indices are real: "absorption of diluted emulsions is essentially
water's", Michels et al. 2008).

Built-in stocks (``STOCK_NAMES``)
---------------------------------
- ``intralipid10/20/30``: sigma_s and its spectral shape from the Michels et al. (2008) Table 4 fits
  mu_s = a lambda^-b [mm^-1, lambda in nm]; the phase matrix from Mie for a volume-weighted
  log-normal of soybean-oil droplets. Intralipid 20%: median 0.27 um, geometric SD 1.55
  (optics-reference.md); Intralipid 10%: 0.189 um / 1.435 and 30%: 0.393 um / 1.545 (fitted here
  [C] to the Michels mu_s and g(lambda) = y0 - s lambda over 400-700 and 860 nm). Oil volume
  fraction from composition (100/200/300 g/L soybean oil at 0.92 g/ml plus 12 g/L egg phospholipid
  at 1.03 g/ml [Est]). Soybean-oil index: Cauchy n = 1.4569 + 5760/lambda^2, i.e. n_D = 1.4735 with
  an Abbe number of ~43 [Est].
- ``whole_milk`` (3.5 % fat) / ``lowfat_milk`` (1.5 % fat): Lorenz-Mie after Frisvad, Christensen
  & Jensen (2007): fat globules log-normal with r_vs = 0.475 um, c_s = 0.285, n_fat Cauchy through
  1.480 (375 nm) / 1.462 (575 nm) / 1.456 (775 nm); casein micelles r_vs = 0.043 um, c_s = 0.23
  [Est], n = 1.503; volume fractions from mass fractions (fat 0.915 g/ml, casein 1.11 g/ml, milk
  1.032 g/ml, casein 2.6 % w/w [Est]); milk-serum index n_water + 0.0085 [Est].

User stocks: :func:`load_stock` reads a TOML file (format in its docstring).
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import mie as _mie
from .water import (
    WATER_DATA_RANGE_NM,
    absorption_PopeFry1997_Segelstein1981,
    check_wavelength_nm,
    refractive_index_DaimonMasumura2007,
)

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

#: Log-normal quadrature nodes used unless a stock or call says otherwise.
DEFAULT_N_QUAD = 48


# ----------------------------------------------------------------------------------------------
# Refractive indices (frozen, hashable)


def _finite(name: str, value, lo: float | None = None, hi: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} = {value!r} is not a number") from None
    if not math.isfinite(v) or (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ValueError(f"{name} = {value!r} outside the allowed range [{lo}, {hi}]")
    return v


@dataclass(frozen=True)
class ConstantIndex:
    """Wavelength-independent index n - i k."""

    n: float
    k: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "n", _finite("n", self.n, 1.0, 3.0))
        object.__setattr__(self, "k", _finite("k", self.k, 0.0, 1.0))

    def complex(self, wavelength_nm) -> np.ndarray:
        wl = np.atleast_1d(np.asarray(wavelength_nm, dtype=float))
        return np.full(wl.shape, complex(self.n, -self.k))


@dataclass(frozen=True)
class CauchyIndex:
    """Cauchy dispersion n(lambda) = A + B/lambda^2 + C/lambda^4 (lambda in nm), constant k."""

    A: float
    B_nm2: float = 0.0
    C_nm4: float = 0.0
    k: float = 0.0

    def __post_init__(self):
        for name, lo, hi in (("A", 1.0, 3.0), ("B_nm2", -1e6, 1e6), ("C_nm4", -1e12, 1e12), ("k", 0.0, 1.0)):
            object.__setattr__(self, name, _finite(name, getattr(self, name), lo, hi))
        n = self.A + self.B_nm2 / np.array(WATER_DATA_RANGE_NM) ** 2 + self.C_nm4 / np.array(WATER_DATA_RANGE_NM) ** 4
        if np.any((n < 1.0) | (n > 3.0)):
            raise ValueError(f"Cauchy index {self} gives n = {n.tolist()} outside [1, 3] at {WATER_DATA_RANGE_NM} nm")

    def complex(self, wavelength_nm) -> np.ndarray:
        wl = np.atleast_1d(np.asarray(wavelength_nm, dtype=float))
        return (self.A + self.B_nm2 / wl ** 2 + self.C_nm4 / wl ** 4) - 1j * self.k


@dataclass(frozen=True)
class TableIndex:
    """Tabulated n(lambda), k(lambda), linearly interpolated; no extrapolation."""

    wavelength_nm: tuple
    n: tuple
    k: tuple = ()

    def __post_init__(self):
        wl = np.asarray(self.wavelength_nm, dtype=float)
        n = np.asarray(self.n, dtype=float)
        k = np.zeros_like(n) if len(self.k) == 0 else np.asarray(self.k, dtype=float)
        if wl.ndim != 1 or wl.size < 2 or n.shape != wl.shape or k.shape != wl.shape:
            raise ValueError(f"index table needs >= 2 rows and equal-length wavelength_nm, n, k "
                             f"(got {wl.shape}, {n.shape}, {k.shape})")
        if not (np.all(np.isfinite(wl)) and np.all(np.diff(wl) > 0)):
            raise ValueError(f"index table wavelength_nm = {wl.tolist()} must be finite and increasing")
        if not (np.all(np.isfinite(n)) and np.all((n >= 1) & (n <= 3))):
            raise ValueError(f"index table n = {n.tolist()} must be finite, inside [1, 3]")
        if not (np.all(np.isfinite(k)) and np.all((k >= 0) & (k <= 1))):
            raise ValueError(f"index table k = {k.tolist()} must be finite, inside [0, 1]")
        for name, arr in (("wavelength_nm", wl), ("n", n), ("k", k)):
            object.__setattr__(self, name, tuple(float(v) for v in arr))

    def complex(self, wavelength_nm) -> np.ndarray:
        wl = np.atleast_1d(np.asarray(wavelength_nm, dtype=float))
        lo, hi = self.wavelength_nm[0], self.wavelength_nm[-1]
        if np.any((wl < lo) | (wl > hi)):
            raise ValueError(f"wavelength_nm = {wl[(wl < lo) | (wl > hi)][:5].tolist()} outside the "
                             f"refractive-index table's range [{lo:g}, {hi:g}] nm")
        return np.interp(wl, self.wavelength_nm, self.n) - 1j * np.interp(wl, self.wavelength_nm, self.k)


RefractiveIndex = ConstantIndex | CauchyIndex | TableIndex


# ----------------------------------------------------------------------------------------------
# Stocks


@dataclass(frozen=True)
class Component:
    """One particle population of a stock: ``volume_fraction`` [-] of the undiluted stock."""

    name: str
    volume_fraction: float
    distribution: _mie.LogNormal | _mie.Tabulated
    index: RefractiveIndex

    def __post_init__(self):
        object.__setattr__(self, "volume_fraction", _finite(f"{self.name}.volume_fraction",
                                                            self.volume_fraction, 0.0, 0.74))


@dataclass(frozen=True)
class MichelsFit:
    """Empirical power-law fit of an emulsion (Michels, Foschum & Kienle 2008, Opt. Express 16:5907).

    mu_s(lambda) = a lambda^-b [mm^-1, lambda in nm] for the undiluted stock;
    g(lambda) = y0 - s lambda.
    """

    a: float
    b: float
    y0: float
    s: float
    citation: str = "Michels, Foschum & Kienle (2008), Opt. Express 16(8):5907, Table 4"

    def sigma_s_per_m(self, wavelength_nm) -> np.ndarray:
        """Undiluted-stock scattering coefficient [1/m] (the fit in mm^-1 times 1000)."""
        wl = check_wavelength_nm(wavelength_nm)
        return 1e3 * self.a * wl ** (-self.b)

    def g(self, wavelength_nm) -> np.ndarray:
        wl = check_wavelength_nm(wavelength_nm)
        return np.clip(self.y0 - self.s * wl, -1.0, 1.0)


@dataclass(frozen=True)
class Stock:
    """An emulsion stock (see module docstring). Frozen and hashable: it keys the Mie cache."""

    name: str
    components: tuple
    host_index_offset: float = 0.0
    fit: MichelsFit | None = None
    description: str = ""
    citation: str = ""
    n_quad: int = DEFAULT_N_QUAD

    def __post_init__(self):
        if not self.name or not isinstance(self.name, str):
            raise ValueError(f"stock name = {self.name!r} must be a non-empty string")
        comps = tuple(self.components)
        if not comps or not all(isinstance(c, Component) for c in comps):
            raise ValueError(f"stock {self.name!r} needs at least one Component")
        object.__setattr__(self, "components", comps)
        object.__setattr__(self, "host_index_offset",
                           _finite(f"{self.name}.host_index_offset", self.host_index_offset, -0.2, 0.2))
        if not (isinstance(self.n_quad, int) and 1 <= self.n_quad <= 512):
            raise ValueError(f"{self.name}.n_quad = {self.n_quad!r} must be an int in [1, 512]")
        if self.volume_fraction <= 0 or self.volume_fraction > 0.74:
            raise ValueError(f"stock {self.name!r} total volume_fraction = {self.volume_fraction} "
                             f"outside (0, 0.74]")

    @property
    def volume_fraction(self) -> float:
        """Total particle volume fraction of the undiluted stock [-]."""
        return float(sum(c.volume_fraction for c in self.components))


def _soybean_oil_index() -> CauchyIndex:
    # n_D(589.3) = 1.4735, n_F - n_C = 0.011 (Abbe number ~43) [Est]
    return CauchyIndex(A=1.4569, B_nm2=5760.0)


def _intralipid(pct: int, a: float, b: float, y0: float, s: float, d_um: float, gsd: float) -> Stock:
    phi = pct * 10 / 920.0 + 12.0 / 1030.0  # g/L oil at 0.92 g/ml + 12 g/L phospholipid at 1.03 g/ml
    return Stock(
        name=f"intralipid{pct}",
        components=(Component("soybean_oil", phi, _mie.LogNormal(d_um, gsd, "volume"), _soybean_oil_index()),),
        host_index_offset=0.0,
        fit=MichelsFit(a=a, b=b, y0=y0, s=s),
        description=f"Intralipid {pct}% fat emulsion: sigma_s from Michels et al. 2008 Table 4, phase "
                    f"matrix from Mie of a volume log-normal ({d_um:g} um, GSD {gsd:g})",
        citation="Michels, Foschum & Kienle (2008) Opt. Express 16(8):5907",
    )


def _milk(name: str, fat_mass_fraction: float) -> Stock:
    rho_milk, rho_fat, rho_casein, casein_mass_fraction = 1.032, 0.915, 1.11, 0.026
    # fat index through Frisvad et al. 2007's 1.480 (375 nm) and 1.456 (775 nm); gives 1.462 at 575 nm
    b = (1.480 - 1.456) / (1 / 375.0 ** 2 - 1 / 775.0 ** 2)
    fat_index = CauchyIndex(A=1.456 - b / 775.0 ** 2, B_nm2=b)
    return Stock(
        name=name,
        components=(
            Component("fat", fat_mass_fraction * rho_milk / rho_fat, _mie.LogNormal.from_frisvad(0.475, 0.285), fat_index),
            Component("casein", casein_mass_fraction * rho_milk / rho_casein,
                      _mie.LogNormal.from_frisvad(0.043, 0.23), ConstantIndex(1.503)),
        ),
        host_index_offset=0.0085,
        description=f"milk, {100 * fat_mass_fraction:g}% fat: Lorenz-Mie of fat globules and casein "
                    f"micelles after Frisvad et al. 2007",
        citation="Frisvad, Christensen & Jensen (2007) ACM Trans. Graph. 26(3):60 (SIGGRAPH)",
    )


def _builtin() -> dict[str, Stock]:
    return {
        "intralipid10": _intralipid(10, 4.857e8, 2.644, 1.018, 8.820e-4, 0.189, 1.435),
        "intralipid20": _intralipid(20, 3.873e8, 2.397, 1.090, 6.812e-4, 0.27, 1.55),
        "intralipid30": _intralipid(30, 2.645e8, 2.199, 1.066, 4.408e-4, 0.393, 1.545),
        "whole_milk": _milk("whole_milk", 0.035),
        "lowfat_milk": _milk("lowfat_milk", 0.015),
    }


_BUILTIN = _builtin()

#: Names accepted by :func:`stock`.
STOCK_NAMES: tuple[str, ...] = tuple(_BUILTIN)


def stock(name: str) -> Stock:
    """Built-in stock by name (one of :data:`STOCK_NAMES`); ValueError otherwise."""
    try:
        return _BUILTIN[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown stock {name!r}; built-in stocks: {', '.join(STOCK_NAMES)} "
                         f"(or load a TOML file with load_stock)") from None


# ----------------------------------------------------------------------------------------------
# TOML stocks


def _parse_distribution(d: dict, where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: distribution must be a table")
    kind = d.get("kind")
    try:
        if kind == "lognormal":
            return _mie.LogNormal(float(d["median_diameter_um"]), float(d["geometric_sd"]),
                                  str(d.get("weighting", "volume")))
        if kind == "frisvad":
            return _mie.LogNormal.from_frisvad(float(d["r_vs_um"]), float(d["c_s"]))
        if kind == "tabulated":
            return _mie.Tabulated(tuple(d["diameter_um"]), tuple(d["weight"]), str(d.get("weighting", "number")))
    except KeyError as exc:
        raise ValueError(f"{where}: distribution kind {kind!r} needs key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    raise ValueError(f"{where}: distribution kind = {kind!r}, expected 'lognormal', 'frisvad' or 'tabulated'")


def _parse_index(d: dict, where: str):
    if not isinstance(d, dict):
        raise ValueError(f"{where}: index must be a table")
    model = d.get("model")
    try:
        if model == "constant":
            return ConstantIndex(float(d["n"]), float(d.get("k", 0.0)))
        if model == "cauchy":
            return CauchyIndex(float(d["A"]), float(d.get("B_nm2", 0.0)), float(d.get("C_nm4", 0.0)),
                               float(d.get("k", 0.0)))
        if model == "table":
            return TableIndex(tuple(d["wavelength_nm"]), tuple(d["n"]), tuple(d.get("k", ())))
    except KeyError as exc:
        raise ValueError(f"{where}: index model {model!r} needs key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{where}: {exc}") from None
    raise ValueError(f"{where}: index model = {model!r}, expected 'constant', 'cauchy' or 'table'")


def load_stock(path) -> Stock:
    """Read a user stock from a TOML file. Raises ValueError naming the file and the bad key.

    Format (all lengths in um, wavelengths in nm)::

        name = "my_emulsion"
        description = "..."            # optional
        citation = "..."               # optional
        host_index_offset = 0.0        # host index minus water's (Daimon & Masumura 2007)
        n_quad = 48                    # optional log-normal quadrature nodes

        [[component]]
        name = "oil"
        volume_fraction = 0.2          # in the undiluted stock
        distribution = { kind = "lognormal", median_diameter_um = 0.27, geometric_sd = 1.55, weighting = "volume" }
        #   or { kind = "frisvad", r_vs_um = 0.475, c_s = 0.285 }
        #   or { kind = "tabulated", diameter_um = [0.1, 0.2], weight = [3, 1], weighting = "number" }
        index = { model = "cauchy", A = 1.4569, B_nm2 = 5760.0, k = 0.0 }
        #   or { model = "constant", n = 1.503 } or { model = "table", wavelength_nm = [...], n = [...], k = [...] }

        [fit]                           # optional: Michels-style mu_s = a lambda^-b [mm^-1], g = y0 - s lambda
        a = 3.873e8
        b = 2.397
        y0 = 1.090
        s = 6.812e-4
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"stock file {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"stock file {p}: not valid TOML ({exc})") from None
    known = {"name", "description", "citation", "host_index_offset", "n_quad", "component", "fit"}
    unknown = set(doc) - known
    if unknown:
        raise ValueError(f"stock file {p}: unknown keys {sorted(unknown)}; allowed {sorted(known)}")
    if "name" not in doc:
        raise ValueError(f"stock file {p}: missing 'name'")
    comps_raw = doc.get("component")
    if not isinstance(comps_raw, list) or not comps_raw:
        raise ValueError(f"stock file {p}: needs at least one [[component]] table")
    comps = []
    for i, c in enumerate(comps_raw):
        where = f"stock file {p}, component #{i + 1}"
        for key in ("volume_fraction", "distribution", "index"):
            if key not in c:
                raise ValueError(f"{where}: missing {key!r}")
        comps.append(Component(str(c.get("name", f"component{i + 1}")),
                               _finite(f"{where}: volume_fraction", c["volume_fraction"], 0.0, 0.74),
                               _parse_distribution(c["distribution"], where), _parse_index(c["index"], where)))
    fit = None
    if "fit" in doc:
        f = doc["fit"]
        try:
            fit = MichelsFit(a=_finite("fit.a", f["a"], 0.0), b=_finite("fit.b", f["b"], 0.0, 8.0),
                             y0=_finite("fit.y0", f["y0"], -1.0, 2.0), s=_finite("fit.s", f["s"], -0.01, 0.01),
                             citation=str(f.get("citation", doc.get("citation", ""))))
        except KeyError as exc:
            raise ValueError(f"stock file {p}: [fit] needs key {exc.args[0]!r} (a, b, y0, s)") from None
    try:
        return Stock(name=str(doc["name"]), components=tuple(comps),
                     host_index_offset=doc.get("host_index_offset", 0.0), fit=fit,
                     description=str(doc.get("description", "")), citation=str(doc.get("citation", "")),
                     n_quad=int(doc.get("n_quad", DEFAULT_N_QUAD)))
    except ValueError as exc:
        raise ValueError(f"stock file {p}: {exc}") from None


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
        L = _finite("path_length_m", path_length_m, 0.0)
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
    return _finite("concentration_scale", concentration_scale, 0.0, 1e3)


def _check_angles(angle_deg) -> np.ndarray:
    if angle_deg is None:
        return DEFAULT_ANGLE_DEG
    ang = np.atleast_1d(np.asarray(angle_deg, dtype=float))
    if ang.ndim != 1 or ang.size == 0 or not np.all(np.isfinite(ang)) or np.any((ang < 0) | (ang > 180)):
        raise ValueError(f"angle_deg must be a non-empty 1-D array inside [0, 180] deg; got {ang[:5].tolist()}")
    if ang.size > 1 and not np.all(np.diff(ang) > 0):
        raise ValueError("angle_deg must be strictly increasing")
    return ang


def resolve_stock(stk) -> Stock:
    """A Stock, or the built-in stock of that name; ValueError otherwise."""
    if isinstance(stk, str):
        return stock(stk)
    if not isinstance(stk, Stock):
        raise ValueError(f"stock must be a Stock or a built-in name ({', '.join(STOCK_NAMES)}); got {stk!r}")
    return stk


def _compute(stk: Stock, f_stock: float, wl: np.ndarray, ang: np.ndarray, scale: float, route: str,
             n_quad: int | None, water: bool) -> dict:
    if route not in ("auto", "fit", "mie"):
        raise ValueError(f"route = {route!r}, expected 'auto', 'fit' or 'mie'")
    if route == "fit" and stk.fit is None:
        raise ValueError(f"route = 'fit' but stock {stk.name!r} has no empirical fit; use 'mie' or 'auto'")
    use_fit = stk.fit is not None and route in ("auto", "fit")
    nq = stk.n_quad if n_quad is None else int(n_quad)
    n_w = refractive_index_DaimonMasumura2007(wl)
    n_host = np.round(n_w + f_stock * stk.host_index_offset, 5)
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
