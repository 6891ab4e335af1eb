"""Polarized phase functions for Mitsuba: the emulsion's Mie scattering matrix, and Rayleigh.

Mitsuba's built-in phase functions return p times the identity Mueller matrix, so scattering never
polarizes light. These plugins return the full single-scattering Mueller matrix of randomly oriented
spheres (Bohren & Huffman 1983, eq. 4.77 and sect. 13.1)::

        | s11 s12  0   0  |
    F = | s12 s11  0   0  |      in the basis (x = e_par, y = e_perp) of the scattering plane,
        |  0   0  s33 s34 |      Q = I_par - I_perp, s_ij in 1/sr with 2 pi int s11 dmu = 1,
        |  0   0 -s34 s33 |      mu = cos(scattering angle), mu = 1 forward (physics convention).

and rotate it into Mitsuba's Stokes bases: light arrives along -wo and leaves along wi (radiance
transport; the roles swap for importance transport), volpath uses the value as it is.

``simscatter_mie`` reads a :class:`simscatter.optics.phase_table.PhaseTable` (the matrix on a regular
grid of wavelength x mu, on the scene's wavelength grid; :func:`mie_props` turns it into the plugin's
properties). Every entry is bilinear in
(wavelength, mu) at each of the path's four wavelengths. Sampling follows the path's first wavelength (volpath samples free paths with
channel 0 too): ``sample1`` picks one of the two bracketing rows with the interpolation weights,
``sample2.x`` picks a mu interval of that row by the alias method (Walker 1977; constant time, no
search), and the rest of ``sample1`` inverts the linear density inside the interval exactly. The
sampling density is therefore the interpolated s11 of the first wavelength, and value/pdf is 1 in
that channel.

``simscatter_rayleigh`` is the analytic small-particle limit (s11 = 3 (1 + mu^2) / 16 pi,
s12 = -3 (1 - mu^2) / 16 pi, s33 = 6 mu / 16 pi, s34 = 0), sampled by inverting its cubic CDF in
closed form: the reference for tests.

Both take ``depolarize = true``: the same s11 with a fully depolarizing matrix (the unpolarized
control). Only spectral polarized variants are supported. In the scalar variant these Python plugins
run one Python call per lane (turbid renders 70-90x slower than with ``hg``, BENCHMARKS.md).
"""
from __future__ import annotations

import numpy as np

from ..optics.phase_table import DEFAULT_MU_NODES, PhaseTable

MIE_PLUGIN = "simscatter_mie"
RAYLEIGH_PLUGIN = "simscatter_rayleigh"


def mie_props(table: PhaseTable, depolarize: bool = False) -> dict:
    """The Mitsuba dict of a ``simscatter_mie`` phase function with this table."""
    import mitsuba as mi
    return {"type": MIE_PLUGIN, "data": mi.TensorXf(table.s.astype(np.float32)),
            "wavelength_min": float(table.wavelength_nm[0]), "wavelength_max": float(table.wavelength_nm[-1]),
            "depolarize": bool(depolarize)}


# ----------------------------------------------------------------------------------------------
# Mitsuba plugins (defined per variant, because they subclass that variant's PhaseFunction)

def _cos_sin_2phi(dr, forward, current, target):
    """cos 2phi, sin 2phi of the signed angle phi from Stokes basis ``current`` to ``target``,
    counter-clockwise looking into the beam (Mitsuba's ``rotate_stokes_basis`` without acos/sincos)."""
    c = dr.dot(current, target)
    s = dr.dot(forward, dr.cross(current, target))
    return c * c - s * s, 2.0 * c * s


def _world_matrix(mi, dr, s11, s12, s33, s34, d_in, d_out, depolarize: bool):
    """The Mueller matrix in Mitsuba's Stokes bases of d_in (incident) and d_out (scattered).

    F is given in the scattering-plane bases (x = e_par = n x d, y = n = e_perp, n = d_in x d_out);
    the result is R(out: e_par -> stokes_basis) F R(in: stokes_basis -> e_par), written out for F's
    block structure (what ``mueller.rotate_mueller_basis`` computes, a test checks it)."""
    M = dr.zeros(mi.Spectrum, dr.width(s11))
    M[0, 0] = s11
    if depolarize:
        return M
    n = dr.cross(d_in, d_out)
    n_len = dr.norm(n)
    fallback = dr.cross(d_in, mi.mueller.stokes_basis(d_in))  # forward/backward: any plane is one
    n = dr.select(n_len > 1e-6, n / dr.maximum(n_len, 1e-30), fallback)
    x_in = dr.normalize(dr.cross(n, d_in))
    x_out = dr.normalize(dr.cross(n, d_out))
    ci, si = _cos_sin_2phi(dr, d_in, mi.mueller.stokes_basis(d_in), x_in)
    co, so = _cos_sin_2phi(dr, d_out, x_out, mi.mueller.stokes_basis(d_out))
    # N = F R_in with R(phi) = [[1,0,0,0],[0,c,s,0],[0,-s,c,0],[0,0,0,1]]
    n1 = (s12, s11 * ci, s11 * si)          # row 1, columns 0..2 (column 3 is 0)
    n2 = (-s33 * si, s33 * ci, s34)          # row 2, columns 1..3 (column 0 is 0)
    M[0, 1] = s12 * ci
    M[0, 2] = s12 * si
    M[1, 0] = co * n1[0]
    M[1, 1] = co * n1[1] + so * n2[0]
    M[1, 2] = co * n1[2] + so * n2[1]
    M[1, 3] = so * n2[2]
    M[2, 0] = -so * n1[0]
    M[2, 1] = -so * n1[1] + co * n2[0]
    M[2, 2] = -so * n1[2] + co * n2[1]
    M[2, 3] = co * n2[2]
    M[3, 1] = s34 * si
    M[3, 2] = -s34 * ci
    M[3, 3] = s33
    return M


def _alias_tables(s11: np.ndarray):
    """Walker/Vose alias tables over the mu intervals of each row, with the trapezoid masses of the
    piecewise-linear s11 as probabilities: (n_rows, n_mu - 1, 2) of (keep probability, alias index)."""
    mass = 0.5 * (s11[:, 1:] + s11[:, :-1])
    out = np.empty(mass.shape + (2,))
    n = mass.shape[1]
    for r, row in enumerate(mass):
        q = row * (n / row.sum())
        prob, alias = np.ones(n), np.arange(n, dtype=float)
        small = [i for i in range(n) if q[i] < 1.0]
        large = [i for i in range(n) if q[i] >= 1.0]
        while small and large:
            lo, hi = small.pop(), large.pop()
            prob[lo], alias[lo] = q[lo], hi
            q[hi] += q[lo] - 1.0
            (small if q[hi] < 1.0 else large).append(hi)
        out[r, :, 0], out[r, :, 1] = prob, alias   # leftovers keep probability 1 (round-off)
    return out
