"""A camera's spectral response with Stokes output: ``simscatter_sensor``, an integrator wrapping volpath.

Mitsuba's ``specfilm`` cannot be combined with ``stokes`` (Mitsuba 3.9), and ``stokes`` writes each
S_k as linear sRGB. This integrator does what ``stokes`` does (rotate the Stokes vector from the
ray's implicit frame into the sensor's: x = image right, y = image up) and then weights the path's
four wavelengths by the response R instead of by the CIE colour-matching functions:

    S_k = mean over the path's wavelengths of  R(l) S_k(l) / p(l)  /  integral R(l) dl

where p is the density Mitsuba drew the wavelengths from (``pdf_rgb_spectrum``: the sensor samples
with ``sample_rgb_spectrum``). A spectrally flat radiance of 1 gives S0 = 1 for any response.
Output: four AOV channels S0..S3 (grayscale) after the film's RGB(A) channels.

The responses themselves (CSV tables, ``cie1931_y`` the default) are the camera's:
:func:`simscatter.camera.load_response`.
"""
from __future__ import annotations

import numpy as np

PLUGIN = "simscatter_sensor"


def regular_response(wl: np.ndarray, r: np.ndarray, step_nm: float = 1.0) -> tuple[float, float, np.ndarray]:
    """The response resampled on a regular grid (Mitsuba's ``regular`` spectrum): (min, max, values)."""
    grid = np.arange(wl[0], wl[-1] + 1e-9, step_nm)
    return float(grid[0]), float(grid[-1]), np.interp(grid, wl, r)


def integrator_dict(inner: dict, wl: np.ndarray, r: np.ndarray) -> dict:
    lo, hi, values = regular_response(wl, r)
    return {"type": PLUGIN, "integrator": inner,
            "response": {"type": "regular", "wavelength_min": lo, "wavelength_max": hi,
                         "values": ", ".join(f"{v:.8g}" for v in values)},
            "response_integral": float(np.trapezoid(values, dx=1.0))}
