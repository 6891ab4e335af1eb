"""Spectral data: the luminance weights of linear sRGB, and from colour-science's datasets the CIE
1931 y-bar response and CIE illuminants.

- ``LUMINANCE``: Rec. 709 / sRGB luminance weights (Y of linear sRGB = CIE Y): a mesh's RGB colours as
  the monochrome camera sees them, and the grayscale of Mitsuba's RGB ``stokes`` output.
- ``cie_y_bar()``: the CIE 1931 2-degree colour-matching function y-bar (CIE 015:2018), 360-830 nm
  in 1 nm steps, from ``colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]``.
- ``illuminant(name)``: the relative spectral power distribution of a CIE illuminant
  (``colour.SDS_ILLUMINANTS``), scaled to 1 at 560 nm (the CIE's normalisation point), 0 outside
  the table's range. ``lighting.spectrum`` names one for the room light and the ceiling panel;
  their ``radiance`` values are then the radiance at 560 nm. "flat" is spectrally flat light.

colour-science is imported only when a spectrum is asked for (it takes ~2 s to import).
"""
from __future__ import annotations

import functools

import numpy as np

from .config import ILLUMINANTS  # noqa: F401 (lighting.spectrum: flat, or an illuminant of SDS_ILLUMINANTS)

FLAT = "flat"
NORMALISED_AT_NM = 560.0
#: Rec. 709 / sRGB luminance weights: Y of linear sRGB = CIE Y
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])


@functools.cache
def cie_y_bar() -> tuple[np.ndarray, np.ndarray]:
    """(wavelength_nm, y-bar) on 360-830 nm, 1 nm steps."""
    import colour
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    wl = np.asarray(cmfs.wavelengths, float)
    return wl, np.asarray(cmfs.values, float)[:, 1].copy()


@functools.cache
def illuminant(name: str) -> tuple[np.ndarray, np.ndarray]:
    """(wavelength_nm, relative power, 1 at 560 nm) of a CIE illuminant."""
    if name == FLAT or name not in ILLUMINANTS:
        raise ValueError(f"no tabulated spectrum for lighting.spectrum = {name!r}")
    import colour
    sd = colour.SDS_ILLUMINANTS[name]
    wl = np.asarray(sd.wavelengths, float)
    v = np.asarray(sd.values, float)
    return wl, v / float(np.interp(NORMALISED_AT_NM, wl, v))


def relative_power(name: str, wavelength_nm: np.ndarray) -> np.ndarray:
    """The spectrum's relative power at the given wavelengths (1 everywhere for "flat")."""
    wl = np.asarray(wavelength_nm, float)
    if name == FLAT:
        return np.ones_like(wl)
    w, v = illuminant(name)
    return np.interp(wl, w, v, left=0.0, right=0.0)


def weighted_ratio(name: str, wl_nm: np.ndarray, response: np.ndarray, transmission=None) -> float:
    """integral R E T dl / integral R T dl: how much brighter a grey surface looks to a camera of
    response R under this spectrum E than under flat light of the same 560 nm radiance (T: an
    optional spectral transmission along the way, default 1)."""
    wl = np.asarray(wl_nm, float)
    r = np.asarray(response, float) * (1.0 if transmission is None else np.asarray(transmission, float))
    return float(np.trapezoid(r * relative_power(name, wl), wl) / np.trapezoid(r, wl))


def radiance_dict(name: str, radiance: float) -> dict:
    """A Mitsuba spectrum: ``radiance`` times the spectrum's relative power (1 nm grid, 360-830 nm)."""
    if name == FLAT:
        return {"type": "spectrum", "value": float(radiance)}
    grid = np.arange(360.0, 831.0)
    vals = float(radiance) * relative_power(name, grid)
    return {"type": "regular", "wavelength_min": float(grid[0]), "wavelength_max": float(grid[-1]),
            "values": ", ".join(f"{v:.8g}" for v in vals)}
