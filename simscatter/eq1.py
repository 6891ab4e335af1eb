"""The paper's Eq. 1 (single-scattering backscatter) evaluated per pixel, with polarization.

The paper (MuS-Polar3D, Eq. 1) models the veiling light as

    I_scat(x, y) = integral_0^R_obj  b[theta(z)] I_source(z) exp(-c R_cam(z)) dR_cam,

a single-scattering integral along the line of sight. For an isotropic point source of intensity
I [W/sr] in the water this is exact for the light that scatters once (radiative transfer equation,
first-order term; e.g. Bohren & Huffman 1983, sect. 3.4 and 13.1): at a point P a distance s along
the refracted camera ray and r from the source,

    dS(lambda) = sigma_s(lambda) F(theta; lambda) [1, 0, 0, 0]^T  I / r^2  exp(-sigma_t(lambda) (r + s)) ds,

with F the normalised Mie scattering matrix (s11, s12, s33, s34 in 1/sr, 2 pi int s11 dmu = 1), so
b(theta) = sigma_s s11(theta) and the scattered Stokes vector of unpolarized light is
sigma_s [s11, s12, 0, 0] in the scattering-plane basis (x = e_par, Q = I_par - I_perp). Here:

1. The line of sight is each pixel-centre ray's first stretch of water after refraction through the
   front wall (:class:`simscatter.render.groundtruth.GroundTruth` ``water_entry_m/dir/path_m``), in
   the object-free scene it ends at the back wall. Gauss-Legendre quadrature in s.
2. The spectral sums are done once per scene, not per pixel: with x = r + s,
   G_k(mu, x) = sum_lambda w(lambda) sigma_s(lambda) s_1k(lambda, mu) exp(-sigma_t(lambda) x),
   w = the sensor's response weights (integral R S dl / integral R dl on a 1 nm grid, with the
   medium's spectra linearly interpolated as Mitsuba's ``regular`` spectrum does). G is piecewise
   linear in mu on the phase table's grid (exact), and tabulated finely in x (bilinear lookup).
   So a pixel costs (nodes) x (a few lookups), independent of the number of wavelengths.
3. Each node's [I, Q] is rotated from its scattering plane into the pixel's plane-of-incidence basis
   at the front wall, (p, s) with s = n_wall x d / |.|; the two wall interfaces (water|glass,
   glass|air) are applied as Fresnel transmission Mueller matrices (Born & Wolf sect. 1.5.3;
   Collett 2005, "Polarized light", ch. 8), the radiance scale (n_air / n_water)^2 of refraction
   (L / n^2 is invariant), and the result rotated into the camera's Stokes frame (x = image right,
   y = image up, looking into the beam: :mod:`simscatter.render.stokes`).

Output: grayscale S0, S1, S2 (S3 = 0 for single scattering of unpolarized light) in the same units
as :func:`simscatter.render.stokes.render_stokes`.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: x = r + s (source -> scatter point -> front wall) is tabulated on this many nodes
X_NODES = 4097
DEFAULT_NODES = 16


@dataclass(frozen=True)
class PointLight:
    """An isotropic point source in the water: spectrally flat radiant intensity [W/sr]."""
    position_m: tuple
    intensity_w_per_sr: float = 1.0

    def mitsuba_dict(self) -> dict:
        return {"type": "point", "position": [float(v) for v in self.position_m],
                "intensity": {"type": "spectrum", "value": float(self.intensity_w_per_sr)}}


@dataclass(frozen=True)
class LineOfSight:
    """Per pixel (flattened): the first stretch of water of the pixel-centre ray (world frame)."""
    entry_m: np.ndarray   # (N, 3)
    dir: np.ndarray       # (N, 3) unit, into the tank
    path_m: np.ndarray    # (N,)
    shape: tuple          # (H, W)

    @classmethod
    def from_groundtruth(cls, gt) -> "LineOfSight":
        h, w = gt.water_path_m.shape
        return cls(np.asarray(gt.water_entry_m, float).reshape(-1, 3), np.asarray(gt.water_dir, float).reshape(-1, 3),
                   np.asarray(gt.water_path_m, float).ravel(), (h, w))


def response_weights(wavelength_nm, response_wl_nm, response, step_nm: float = 1.0):
    """A fine wavelength grid and weights w with sum w f = integral R f dl / integral R dl (trapezoid),
    on the response's own support intersected with the medium's grid."""
    lo = max(float(response_wl_nm[0]), float(wavelength_nm[0]))
    hi = min(float(response_wl_nm[-1]), float(wavelength_nm[-1]))
    grid = np.arange(lo, hi + 1e-9, step_nm)
    r = np.interp(grid, response_wl_nm, response)
    w = r * step_nm
    w[[0, -1]] *= 0.5
    return grid, w / w.sum()


def _interp_rows(wavelength_nm, rows, grid):
    """Linear interpolation of (n_wl, ...) rows onto ``grid`` (Mitsuba's regular-spectrum rule)."""
    wl = np.asarray(wavelength_nm, float)
    j = np.clip(np.searchsorted(wl, grid, side="right") - 1, 0, len(wl) - 2)
    f = ((grid - wl[j]) / (wl[j + 1] - wl[j]))
    f = f.reshape((-1,) + (1,) * (rows.ndim - 1))
    return (1.0 - f) * rows[j] + f * rows[j + 1]


@dataclass(frozen=True)
class SpectralKernel:
    """G_k(mu, x) = sum_l w_l sigma_s(l) s_1k(l, mu) exp(-sigma_t(l) x) for k = 1 (s11), 2 (s12)."""
    mu: np.ndarray       # (n_mu,) regular -1..1
    x_m: np.ndarray      # (n_x,) regular 0..x_max
    g11: np.ndarray      # (n_mu, n_x) [1/(m sr)]
    g12: np.ndarray

    @classmethod
    def build(cls, medium, response_wl_nm, response, x_max_m: float, n_x: int = X_NODES) -> "SpectralKernel":
        table = medium.phase_table
        if table is None:
            raise ValueError("Eq. 1 needs a scattering medium with the Mie table (dose > 0, phase = 'mie')")
        wl = np.asarray(medium.wavelength_nm, float)
        grid, w = response_weights(wl, response_wl_nm, response)
        keep = w > 0
        grid, w = grid[keep], w[keep]
        sig_s = _interp_rows(wl, np.asarray(medium.sigma_s_per_m, float), grid)
        sig_t = _interp_rows(wl, np.asarray(medium.sigma_t_per_m, float), grid)
        s = _interp_rows(np.asarray(table.wavelength_nm, float), np.asarray(table.s[..., :2]), grid)  # (n_l, n_mu, 2)
        x = np.linspace(0.0, float(x_max_m), int(n_x))
        att = np.exp(-np.outer(sig_t, x))                      # (n_l, n_x)
        a = (w * sig_s)[:, None, None] * s                     # (n_l, n_mu, 2)
        g11 = a[..., 0].T @ att                                 # (n_mu, n_x)
        g12 = a[..., 1].T @ att
        return cls(np.asarray(table.mu, float), x, g11, g12)

    def __call__(self, mu: np.ndarray, x: np.ndarray):
        """Bilinear lookup: (G11, G12) at (mu, x), same shapes."""
        n_mu, n_x = len(self.mu), len(self.x_m)
        fm = (np.clip(mu, -1.0, 1.0) + 1.0) * (0.5 * (n_mu - 1))
        im = np.minimum(fm.astype(np.int32), n_mu - 2)
        fm -= im
        fx = np.clip(x, 0.0, self.x_m[-1]) * ((n_x - 1) / self.x_m[-1])
        ix = np.minimum(fx.astype(np.int32), n_x - 2)
        fx -= ix
        tab = self._packed()
        k = im * n_x + ix
        v0 = tab[k] * (1.0 - fx)[..., None] + tab[k + 1] * fx[..., None]
        v1 = tab[k + n_x] * (1.0 - fx)[..., None] + tab[k + n_x + 1] * fx[..., None]
        v = v0 + (v1 - v0) * fm[..., None]
        return v[..., 0], v[..., 1]

    def _packed(self):
        p = self.__dict__.get("_tab")
        if p is None:
            p = np.stack([self.g11.ravel(), self.g12.ravel()], axis=-1)
            object.__setattr__(self, "_tab", p)
        return p


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-300)


def _cos_sin_2phi(d, x_from, x_to):
    """cos 2phi, sin 2phi of the angle phi from basis x_from to x_to, about propagation d
    (counter-clockwise looking into the beam, y = d x x)."""
    c = np.sum(x_from * x_to, axis=-1)
    s = np.sum(d * np.cross(x_from, x_to), axis=-1)
    n2 = np.maximum(c * c + s * s, 1e-300)
    return (c * c - s * s) / n2, 2.0 * c * s / n2


def fresnel_t(cos_i, n_i, n_t):
    """Power transmittances (T_s, T_p) and cos of the refracted angle at a smooth interface."""
    sin_t2 = (n_i / n_t) ** 2 * np.maximum(0.0, 1.0 - cos_i ** 2)
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin_t2))
    rs = (n_i * cos_i - n_t * cos_t) / (n_i * cos_i + n_t * cos_t)
    rp = (n_t * cos_i - n_i * cos_t) / (n_t * cos_i + n_i * cos_t)
    return 1.0 - rs * rs, 1.0 - rp * rp, cos_t


def wall_mueller(cos_water, water_ior, glass_ior, air_ior):
    """(a, b, c) of the front wall's transmission Mueller matrix water -> glass -> air in the (p, s)
    basis (Q = I_p - I_s), radiance scale (n_air/n_water)^2 included:
    [[a, b, 0, 0], [b, a, 0, 0], [0, 0, c, 0], [0, 0, 0, c]]."""
    ts1, tp1, cos_g = fresnel_t(cos_water, water_ior, glass_ior)
    ts2, tp2, _ = fresnel_t(cos_g, glass_ior, air_ior)
    ts, tp = ts1 * ts2, tp1 * tp2
    k = (air_ior / water_ior) ** 2
    return k * 0.5 * (tp + ts), k * 0.5 * (tp - ts), k * np.sqrt(tp * ts)


def evaluate_point(los: LineOfSight, light: PointLight, kernel: SpectralKernel, *, water_ior: float,
                   glass_ior: float, air_ior: float, camera_up=(0.0, 1.0, 0.0), wall_normal=(0.0, 0.0, 1.0),
                   nodes: int = DEFAULT_NODES, chunk: int = 1 << 14) -> np.ndarray:
    """Eq. 1 for one point light: (H, W, 4) grayscale S0, S1, S2, S3 (= 0) in the camera frame.

    ``wall_normal``: the front wall's outward normal (towards the camera). Pixels whose ray never
    reaches the water get 0.

    The scattering plane of every point on a pixel's ray is the plane through the ray and the light,
    so one rotation per pixel takes the summed [I, Q] into the wall's (p, s) basis: with v = entry - source,
    the plane's normal n = d_in x d_out has components (n.p, n.s) proportional to (v.s, -v.p), and
    e_perp = n, e_par = n x d_out is at 90 degrees from it: Q' = -cos(2 chi) Q, U' = -sin(2 chi) Q."""
    n_pix = los.path_m.size
    out = np.zeros((n_pix, 4))
    t, wq = np.polynomial.legendre.leggauss(int(nodes))
    t, wq = 0.5 * (t + 1.0), 0.5 * wq                     # on [0, 1]
    src = np.asarray(light.position_m, float)
    nz = np.asarray(wall_normal, float)
    up = np.asarray(camera_up, float)
    for a in range(0, n_pix, chunk):
        sl = slice(a, min(a + chunk, n_pix))
        L = los.path_m[sl]
        ok = L > 0
        e, w, L = los.entry_m[sl][ok], los.dir[sl][ok], L[ok]
        if not len(L):
            continue
        v = e - src
        vw = np.sum(v * w, axis=-1)
        vv = np.sum(v * v, axis=-1)
        s_m = L[:, None] * t[None, :]                       # (n, q) distance from the wall
        r2 = np.maximum(vv[:, None] + s_m * (2.0 * vw[:, None] + s_m), 1e-24)   # |e + s w - src|^2
        r = np.sqrt(r2)
        mu = -(vw[:, None] + s_m) / r                       # d_in . d_out, d_out = -w
        g11, g12 = kernel(mu, r + s_m)
        wgt = (wq[None, :] * L[:, None]) * (light.intensity_w_per_sr / r2)
        S0 = np.sum(g11 * wgt, axis=1)
        Q = np.sum(g12 * wgt, axis=1)
        # the wall's (p, s) basis for the light leaving along d_out = -w: s = n_wall x d_out, p = s x d_out
        d_out = -w
        s_ax = np.cross(nz, d_out)
        small = np.linalg.norm(s_ax, axis=-1) < 1e-9       # the ray along the wall normal: any plane
        s_ax[small] = np.cross(d_out[small], [1.0, 0.0, 0.0])
        s_ax = _unit(s_ax)
        p_w = np.cross(s_ax, d_out)
        na, nb = np.sum(v * s_ax, axis=-1), -np.sum(v * p_w, axis=-1)
        n2 = na * na + nb * nb
        c2 = np.divide(na * na - nb * nb, n2, out=np.ones_like(n2), where=n2 > 1e-24)
        s2 = np.divide(2.0 * na * nb, n2, out=np.zeros_like(n2), where=n2 > 1e-24)
        Sp, Up = -c2 * Q, -s2 * Q
        # front wall: Fresnel transmission in (p, s), then the air direction and the camera frame
        cos_w = np.clip(np.sum(d_out * nz, axis=-1), 0.0, 1.0)
        ma, mb, mc = wall_mueller(cos_w, water_ior, glass_ior, air_ior)
        S0, Sp, Up = ma * S0 + mb * Sp, mb * S0 + ma * Sp, mc * Up
        tang = d_out - cos_w[:, None] * nz
        d_air = tang * (water_ior / air_ior)
        d_air = d_air + np.sqrt(np.maximum(0.0, 1.0 - np.sum(d_air ** 2, -1)))[:, None] * nz
        p_a = np.cross(s_ax, d_air)
        x_cam = _unit(np.cross(-d_air, up))
        c2, s2 = _cos_sin_2phi(d_air, p_a, x_cam)
        idx = np.arange(sl.start, sl.stop)[ok]
        out[idx, 0] = S0
        out[idx, 1] = Sp * c2 + Up * s2
        out[idx, 2] = -Sp * s2 + Up * c2
    out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    return out.reshape(los.shape + (4,))


def dop(stokes: np.ndarray) -> np.ndarray:
    """Degree of linear polarization sqrt(S1^2 + S2^2) / S0 (0 where S0 <= 0)."""
    s0 = stokes[..., 0]
    lin = np.hypot(stokes[..., 1], stokes[..., 2])
    return np.divide(lin, s0, out=np.zeros_like(s0), where=s0 > 0)
