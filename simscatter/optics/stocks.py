"""Emulsion stocks: particle components (size distribution, volume fraction, index) in a host, an
optional empirical scattering fit, and the built-in catalogue. Units: sizes [um], wavelengths [nm].

A :class:`Stock` is one or more particle :class:`Component` s (size distribution, volume fraction in
the stock, refractive index n - ik as a function of wavelength) in a host whose index is water's
(Daimon & Masumura 2007) plus ``host_index_offset``. A stock may carry an empirical scattering fit
(:class:`MichelsFit`, Michels, Foschum & Kienle 2008) which then replaces the Mie magnitude of
sigma_s (route "fit"); the Mie tables of its size distribution still give the phase matrix.
Source tags ([C], [Est]) as defined in docs/scene-file.md, "Units and source tags".

Built-in stocks (``STOCK_NAMES``)
---------------------------------
- ``intralipid10/20/30``: sigma_s and its spectral shape from the Michels et al. (2008) Table 4 fits
  mu_s = a lambda^-b [mm^-1, lambda in nm]; the phase matrix from Mie for a volume-weighted
  log-normal of soybean-oil droplets. Intralipid 20%: median 0.27 um, geometric SD 1.55
  [Est]; Intralipid 10%: 0.189 um / 1.435 and 30%: 0.393 um / 1.545 (fitted here
  [C] to the Michels mu_s and g(lambda) = y0 - s lambda over 400-700 and 860 nm). Oil volume
  fraction from composition (100/200/300 g/L soybean oil at 0.92 g/ml plus 12 g/L egg phospholipid
  at 1.03 g/ml [Est]). Soybean-oil index: Cauchy n = 1.4569 + 5760/lambda^2, i.e. n_D = 1.4735 with
  an Abbe number of ~43 [Est].
- ``whole_milk`` (3.5 % fat) / ``lowfat_milk`` (1.5 % fat): Lorenz-Mie after Frisvad, Christensen
  & Jensen (2007): fat globules log-normal with r_vs = 0.475 um, c_s = 0.285, n_fat Cauchy through
  1.480 (375 nm) / 1.462 (575 nm) / 1.456 (775 nm); casein micelles r_vs = 0.043 um, c_s = 0.23
  [Est], n = 1.503; volume fractions from mass fractions (fat 0.915 g/ml, casein 1.11 g/ml, milk
  1.032 g/ml, casein 2.6 % w/w [Est]); milk-serum index n_water + 0.0085 [Est].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import mie as _mie
from .index import CauchyIndex, ConstantIndex, RefractiveIndex, finite
from .water import check_wavelength_nm

#: Log-normal quadrature nodes used unless a stock or call says otherwise.
DEFAULT_N_QUAD = 48


@dataclass(frozen=True)
class Component:
    """One particle population of a stock: ``volume_fraction`` [-] of the undiluted stock."""

    name: str
    volume_fraction: float
    distribution: _mie.LogNormal | _mie.Tabulated
    index: RefractiveIndex

    def __post_init__(self):
        object.__setattr__(self, "volume_fraction", finite(f"{self.name}.volume_fraction",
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
                           finite(f"{self.name}.host_index_offset", self.host_index_offset, -0.2, 0.2))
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


def builtin_stocks() -> dict[str, Stock]:
    """The built-in stocks by name (new objects on each call)."""
    return {
        "intralipid10": _intralipid(10, 4.857e8, 2.644, 1.018, 8.820e-4, 0.189, 1.435),
        "intralipid20": _intralipid(20, 3.873e8, 2.397, 1.090, 6.812e-4, 0.27, 1.55),
        "intralipid30": _intralipid(30, 2.645e8, 2.199, 1.066, 4.408e-4, 0.393, 1.545),
        "whole_milk": _milk("whole_milk", 0.035),
        "lowfat_milk": _milk("lowfat_milk", 0.015),
    }


_BUILTIN = builtin_stocks()

#: Names accepted by :func:`stock`.
STOCK_NAMES: tuple[str, ...] = tuple(_BUILTIN)


def stock(name: str) -> Stock:
    """Built-in stock by name (one of :data:`STOCK_NAMES`); ValueError otherwise."""
    try:
        return _BUILTIN[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown stock {name!r}; built-in stocks: {', '.join(STOCK_NAMES)} "
                         f"(or the path of a stock TOML file)") from None


def resolve_stock(stk) -> Stock:
    """A Stock, or the built-in stock of that name; ValueError otherwise."""
    if isinstance(stk, str):
        return stock(stk)
    if not isinstance(stk, Stock):
        raise ValueError(f"stock must be a Stock or a built-in name ({', '.join(STOCK_NAMES)}); got {stk!r}")
    return stk
