"""The single-scattering matrix of a medium on a regular (wavelength, mu) grid: the data the
polarizing phase function ``simscatter_mie`` (:mod:`simscatter.render.phase`) reads. Numpy only.

Conventions (Bohren & Huffman 1983, eq. 4.77): s11, s12, s33, s34 in 1/sr in the scattering-plane
basis, Q = I_par - I_perp, mu = cos(scattering angle), mu = 1 forward.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import DEFAULT_MU_NODES  # the scene's default (medium.phase_mu_nodes)


@dataclass(frozen=True, eq=False)
class PhaseTable:
    """Normalised scattering matrix on a regular (wavelength, mu) grid.

    ``wavelength_nm`` (n_wl,) regular [nm]; ``mu`` = cos(theta) (n_mu,) regular from -1 to 1;
    ``s`` (n_wl, n_mu, 4) [1/sr]: s11, s12, s33, s34 at each node, every row scaled so that the
    piecewise-linear s11 integrates to 1 over the sphere exactly (2 pi trapezoid in mu).
    """
    wavelength_nm: np.ndarray
    mu: np.ndarray
    s: np.ndarray
    source: str = ""

    def __post_init__(self):
        wl, mu, s = (np.asarray(a, dtype=np.float64) for a in (self.wavelength_nm, self.mu, self.s))
        if wl.ndim != 1 or wl.size < 1 or (wl.size > 1 and not np.allclose(np.diff(wl), wl[1] - wl[0])):
            raise ValueError("PhaseTable: wavelength_nm must be a regular 1-D grid")
        if wl.size > 1 and wl[1] <= wl[0]:
            raise ValueError("PhaseTable: wavelength_nm must increase")
        if mu.ndim != 1 or mu.size < 3 or not np.allclose(mu, np.linspace(-1.0, 1.0, mu.size), atol=1e-7):
            raise ValueError("PhaseTable: mu must be a regular grid from -1 to 1 with >= 3 nodes")
        if s.shape != (wl.size, mu.size, 4):
            raise ValueError(f"PhaseTable: s has shape {s.shape}, expected {(wl.size, mu.size, 4)}")
        if not np.all(np.isfinite(s)) or np.any(s[..., 0] < 0):
            raise ValueError("PhaseTable: s must be finite with s11 >= 0")
        norm = 2.0 * np.pi * np.trapezoid(s[..., 0], mu, axis=1)
        if np.any(norm <= 0):
            raise ValueError("PhaseTable: s11 is zero at some wavelength")
        s = s / norm[:, None, None]
        # |s12|, |s33|, |s34| <= s11 for any physical Mueller matrix; clip the last-digit excursions
        s[..., 1:] = np.clip(s[..., 1:], -s[..., :1], s[..., :1])
        for name, a in (("wavelength_nm", wl), ("mu", np.linspace(-1.0, 1.0, mu.size)), ("s", s)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def g(self) -> np.ndarray:
        """Asymmetry parameter of the interpolated table per wavelength [-]."""
        return 2.0 * np.pi * np.trapezoid(self.s[..., 0] * self.mu, self.mu, axis=1)

    def single_scatter_dolp(self, mu) -> np.ndarray:
        """Degree of linear polarization -s12/s11 of once-scattered unpolarized light at ``mu``,
        shape (n_wl, len(mu)) (signed: < 0 where the light is polarized in the scattering plane)."""
        mu = np.atleast_1d(np.asarray(mu, float))
        return np.stack([-np.interp(mu, self.mu, r[:, 1]) / np.interp(mu, self.mu, r[:, 0]) for r in self.s])

    @classmethod
    def from_optics(cls, mo, n_mu: int = DEFAULT_MU_NODES, wavelength_nm=None) -> "PhaseTable":
        """Table from a :class:`simscatter.optics.MediumOptics` (angles in degrees), resampled onto a
        regular mu grid; ``wavelength_nm`` relabels the rows (e.g. the render grid when the optics
        were evaluated at clamped wavelengths)."""
        mu = np.linspace(-1.0, 1.0, int(n_mu))
        mu_src = np.cos(np.radians(np.asarray(mo.angle_deg, float)))[::-1]  # increasing
        s = np.stack([np.stack([np.interp(mu, mu_src, np.asarray(getattr(mo, k))[i, ::-1])
                                for k in ("s11", "s12", "s33", "s34")], axis=-1)
                      for i in range(len(mo.wavelength_nm))])
        wl = mo.wavelength_nm if wavelength_nm is None else wavelength_nm
        return cls(wl, mu, s, source=f"Mie, stock {mo.stock_name}")

    @classmethod
    def from_function(cls, s11, s12=None, s33=None, s34=None, n_mu: int = DEFAULT_MU_NODES,
                      wavelength_nm=(550.0,), source: str = "function") -> "PhaseTable":
        """Wavelength-independent table from functions of mu (missing elements: depolarizing zeros)."""
        mu = np.linspace(-1.0, 1.0, int(n_mu))
        cols = [np.broadcast_to(np.asarray(f(mu) if f else np.zeros_like(mu), float), mu.shape)
                for f in (s11, s12, s33, s34)]
        s = np.broadcast_to(np.stack(cols, axis=-1), (len(wavelength_nm), mu.size, 4))
        return cls(np.asarray(wavelength_nm, float), mu, s, source=source)
