"""Refractive-index models of particles: constant, Cauchy and tabulated, n - ik of wavelength [nm].

Frozen and hashable (stocks built from them key the Mie caches).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .water import WATER_DATA_RANGE_NM


def finite(name: str, value, lo: float | None = None, hi: float | None = None) -> float:
    """``value`` as a float if finite and inside [lo, hi] (None: open), else ValueError naming it."""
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
        object.__setattr__(self, "n", finite("n", self.n, 1.0, 3.0))
        object.__setattr__(self, "k", finite("k", self.k, 0.0, 1.0))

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
            object.__setattr__(self, name, finite(name, getattr(self, name), lo, hi))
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
