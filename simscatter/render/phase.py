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

import functools

import numpy as np

from ..optics.phase_table import DEFAULT_MU_NODES, PhaseTable  # noqa: F401 (PhaseTable: re-exported)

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


@functools.cache
def _classes(variant: str):
    import drjit as dr
    import mitsuba as mi
    jit = dr.is_jit_v(mi.Float)

    def flat(a):
        a = np.ascontiguousarray(a, dtype=np.float32).ravel()
        if not jit:
            return a  # scalar variant: one lane per call, plain indexing
        # copied into Dr.Jit's own (aligned) memory: on LLVM mi.Float(ndarray) maps numpy's buffer,
        # and whether Dr.Jit emits packet gathers depends on its address, so every new scene traced
        # a different kernel (a recompile per capture)
        return mi.Float(a.tolist())

    def gather(dtype, source, index, active):
        if jit:
            return dr.gather(dtype, source, index, active)
        width = {mi.Vector4f: 4, mi.Vector2f: 2}.get(dtype)
        if width:
            return dtype(*(float(v) for v in source[width * int(index): width * int(index) + width]))
        return dtype(source[int(index)])

    class _Polarized(mi.PhaseFunction):
        """Shared frame handling: subclasses give elements(mu, wavelengths) and sample_mu."""

        def __init__(self, props):
            mi.PhaseFunction.__init__(self, props)
            self.depolarize = bool(props.get("depolarize", False))
            self.m_flags = mi.PhaseFunctionFlags.Anisotropic

        def _value(self, ctx, mei, wo, active):
            radiance = ctx.mode == mi.TransportMode.Radiance
            wo_hat = wo if radiance else mei.wi      # light arrives along -wo_hat ...
            wi_hat = mei.wi if radiance else wo      # ... and leaves along wi_hat
            d_in, d_out = -wo_hat, wi_hat
            mu = dr.clip(dr.dot(d_in, d_out), -1.0, 1.0)
            s11, s12, s33, s34, pdf = self.elements(mu, mei.wavelengths, active)
            return _world_matrix(mi, dr, s11, s12, s33, s34, d_in, d_out, self.depolarize), pdf

        def eval_pdf(self, ctx, mei, wo, active=True):
            M, pdf = self._value(ctx, mei, wo, active)
            return dr.select(active, M, 0.0), dr.select(active, pdf, 0.0)

        def sample(self, ctx, mei, sample1, sample2, active=True):
            mu = self.sample_mu(sample1, sample2.x, mei.wavelengths, active)
            sin_t = dr.safe_sqrt(1.0 - mu * mu)
            sin_p, cos_p = dr.sincos(2.0 * dr.pi * sample2.y)
            # physics convention: the light keeps travelling along -wo (forward = -wi); Mitsuba's
            # wo points away from the interaction, towards where the light comes from
            wo = -mei.to_world(mi.Vector3f(sin_t * cos_p, sin_t * sin_p, mu))
            M, pdf = self._value(ctx, mei, wo, active)
            weight = M * dr.rcp(dr.maximum(pdf, 1e-30))
            ok = active & (pdf > 0)
            return wo, dr.select(ok, weight, 0.0), dr.select(ok, pdf, 0.0)

    class MiePhase(_Polarized):
        def __init__(self, props):
            _Polarized.__init__(self, props)
            if "data" not in props:
                raise ValueError(f"{MIE_PLUGIN}: needs 'data', a (n_wavelength, n_mu, 4) tensor (mie_props)")
            s = np.array(props["data"], dtype=np.float64)
            if s.ndim != 3 or s.shape[2] != 4 or s.shape[1] < 3:
                raise ValueError(f"{MIE_PLUGIN}: 'data' has shape {s.shape}, expected (n_wavelength, n_mu >= 3, 4)")
            wl_min = float(props.get("wavelength_min", 550.0))
            wl_max = float(props.get("wavelength_max", wl_min))
            self.table = t = PhaseTable(np.linspace(wl_min, wl_max, s.shape[0]), np.linspace(-1, 1, s.shape[1]), s)
            self.n_wl, self.n_mu = len(t.wavelength_nm), len(t.mu)
            self.wl_min = wl_min
            self.inv_dwl = (self.n_wl - 1) / (wl_max - wl_min) if self.n_wl > 1 else 0.0
            self.row_step = 1 if self.n_wl > 1 else 0   # a single row brackets itself
            self.inv_dmu = (self.n_mu - 1) / 2.0
            # mu-major layout: the four path wavelengths at one mu are neighbours in memory
            self.data = flat(np.swapaxes(t.s, 0, 1))
            self.alias = flat(_alias_tables(t.s[..., 0]))   # indices < 2^24: exact as float32

        def _row(self, wavelength):
            """Lower bracketing row of each wavelength and the upper row's weight."""
            r = dr.clip((wavelength - self.wl_min) * self.inv_dwl, 0.0, float(self.n_wl - 1))
            j = dr.minimum(mi.UInt32(r), max(self.n_wl - 2, 0))
            return j, r - mi.Float(j)

        def elements(self, mu, wavelengths, active):
            m = (mu + 1.0) * self.inv_dmu
            k = dr.minimum(mi.UInt32(m), self.n_mu - 2)
            a = m - mi.Float(k)
            kw = k * self.n_wl
            out = [[None] * 4 for _ in range(4)]
            for c in range(4):
                j, t = self._row(wavelengths[c])
                i0 = kw + j                      # (k, j); (k + 1, j) is n_wl further
                i1 = i0 + self.row_step          # (k, j + 1)
                lo = dr.lerp(gather(mi.Vector4f, self.data, i0, active),
                             gather(mi.Vector4f, self.data, i1, active), t)
                hi = dr.lerp(gather(mi.Vector4f, self.data, i0 + self.n_wl, active),
                             gather(mi.Vector4f, self.data, i1 + self.n_wl, active), t)
                v = dr.lerp(lo, hi, a)
                for e in range(4):
                    out[e][c] = v[e]
            s11, s12, s33, s34 = (mi.UnpolarizedSpectrum(*o) for o in out)
            return s11, s12, s33, s34, out[0][0]   # pdf: s11 at the first wavelength

        def sample_mu(self, sample1, u, wavelengths, active):
            j, t = self._row(wavelengths[0])
            upper = sample1 < t                           # the upper row with probability t
            row = j + dr.select(upper, self.row_step, 0)
            w = dr.select(upper, sample1 / dr.maximum(t, 1e-30), (sample1 - t) / dr.maximum(1.0 - t, 1e-30))
            # the interval: alias method (O(1), no search) ...
            n_int = self.n_mu - 1
            x = u * n_int
            i = dr.minimum(mi.UInt32(x), n_int - 1)
            keep, other = gather(mi.Vector2f, self.alias, row * n_int + i, active)
            k = dr.select(x - mi.Float(i) < keep, i, mi.UInt32(other))
            # ... then the position in it, from the rest of sample1: solve, for the linear density
            # y0 + (y1 - y0) x / h, y0 x + (y1 - y0) x^2 / (2h) = w h (y0 + y1) / 2 (stable root)
            h = 2.0 / (self.n_mu - 1)
            y0 = gather(mi.Float, self.data, (k * self.n_wl + row) * 4, active)
            y1 = gather(mi.Float, self.data, ((k + 1) * self.n_wl + row) * 4, active)
            r = dr.clip(w, 0.0, 1.0) * h * 0.5 * (y0 + y1)
            x = 2.0 * r * dr.rcp(dr.maximum(y0 + dr.safe_sqrt(y0 * y0 + 2.0 * (y1 - y0) * r / h), 1e-30))
            return dr.clip(-1.0 + mi.Float(k) * h + dr.clip(x, 0.0, h), -1.0, 1.0)

        def to_string(self):
            return (f"MiePhase[n_wavelength={self.n_wl}, n_mu={self.n_mu}, depolarize={self.depolarize}, "
                    f"g(first row)={float(self.table.g[0]):.4f}]")

    class RayleighPhase(_Polarized):
        K = 3.0 / (16.0 * np.pi)

        def elements(self, mu, wavelengths, active):
            mu2 = mu * mu
            s11 = mi.UnpolarizedSpectrum(self.K * (1.0 + mu2))
            s12 = mi.UnpolarizedSpectrum(-self.K * (1.0 - mu2))
            s33 = mi.UnpolarizedSpectrum(2.0 * self.K * mu)
            return s11, s12, s33, mi.UnpolarizedSpectrum(0.0), self.K * (1.0 + mu2)

        def sample_mu(self, sample1, u, wavelengths, active):
            # CDF (3/8)(mu + mu^3/3 + 4/3) = u  <=>  mu^3 + 3 mu + (4 - 8u) = 0 (one real root, Cardano)
            q = 4.0 - 8.0 * u
            d = dr.sqrt(q * q / 4.0 + 1.0)
            return dr.clip(dr.cbrt(-q / 2.0 + d) + dr.cbrt(-q / 2.0 - d), -1.0, 1.0)

        def to_string(self):
            return f"RayleighPhase[depolarize={self.depolarize}]"

    return MiePhase, RayleighPhase


def register() -> None:
    """Register ``simscatter_mie`` and ``simscatter_rayleigh`` with the active Mitsuba variant."""
    import mitsuba as mi

    from .variant import register_plugin
    mie, rayleigh = _classes(mi.variant())
    register_plugin("phase", MIE_PLUGIN, mie)
    register_plugin("phase", RAYLEIGH_PLUGIN, rayleigh)
