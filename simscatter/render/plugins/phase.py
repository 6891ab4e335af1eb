"""The polarized phase functions' Mitsuba classes, ``simscatter_mie`` and ``simscatter_rayleigh``
(the models and their parameters: :mod:`simscatter.render.phase`)."""
from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np

from ..phase import MIE_PLUGIN, PhaseTable, _alias_tables, _world_matrix

VARIANT = mi.variant()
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

