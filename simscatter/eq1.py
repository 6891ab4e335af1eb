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

:func:`evaluate_rig` does the same for the rig's own lights outside the tank (environment, ceiling
panel, backdrop): I_source becomes the incident Stokes radiance at each node from every direction,
traced back through the walls (Fresnel, Snell, total internal reflection, reflected branches); see
the comment above :class:`RigLights`.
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
    g33: np.ndarray | None = None   # with ``full=True``: s33, s34 too (polarized incident light)
    g34: np.ndarray | None = None

    @classmethod
    def build(cls, medium, response_wl_nm, response, x_max_m: float, n_x: int = X_NODES,
              full: bool = False) -> "SpectralKernel":
        table = medium.phase_table
        if table is None:
            raise ValueError("Eq. 1 needs a scattering medium with the Mie table (dose > 0, phase = 'mie')")
        wl = np.asarray(medium.wavelength_nm, float)
        grid, w = response_weights(wl, response_wl_nm, response)
        keep = w > 0
        grid, w = grid[keep], w[keep]
        sig_s = _interp_rows(wl, np.asarray(medium.sigma_s_per_m, float), grid)
        sig_t = _interp_rows(wl, np.asarray(medium.sigma_t_per_m, float), grid)
        k = 4 if full else 2
        s = _interp_rows(np.asarray(table.wavelength_nm, float), np.asarray(table.s[..., :k]), grid)  # (n_l, n_mu, k)
        x = np.linspace(0.0, float(x_max_m), int(n_x))
        att = np.exp(-np.outer(sig_t, x))                      # (n_l, n_x)
        a = (w * sig_s)[:, None, None] * s                     # (n_l, n_mu, k)
        g = [a[..., i].T @ att for i in range(k)]               # (n_mu, n_x) each
        return cls(np.asarray(table.mu, float), x, *g)

    def __call__(self, mu: np.ndarray, x: np.ndarray):
        """Bilinear lookup: (G11, G12) at (mu, x), same shapes (G33, G34 too for a ``full`` kernel)."""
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
        return tuple(v[..., i] for i in range(v.shape[-1]))

    def _packed(self):
        p = self.__dict__.get("_tab")
        if p is None:
            gs = [self.g11, self.g12] + ([self.g33, self.g34] if self.g33 is not None else [])
            p = np.stack([g.ravel() for g in gs], axis=-1)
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


def fresnel_r(cos_i, cos_t, n_i, n_t):
    """Fresnel amplitude reflection coefficients (r_s, r_p) for the cosines of the incident and
    refracted angles (real, or complex beyond the critical angle); r_p with the sign that makes the
    Jones matrix diag(r_s, r_p) in the bases x = s, y = d x s on both sides (r_p = -r_s at normal
    incidence)."""
    rs = (n_i * cos_i - n_t * cos_t) / (n_i * cos_i + n_t * cos_t)
    rp = (n_t * cos_i - n_i * cos_t) / (n_t * cos_i + n_i * cos_t)
    return rs, rp


def fresnel_t(cos_i, n_i, n_t):
    """Power transmittances (T_s, T_p) = 1 - r^2 and cos of the refracted angle at a smooth interface
    (real arithmetic; cos_t = 0 and T = 0 beyond the critical angle)."""
    sin_t2 = (n_i / n_t) ** 2 * np.maximum(0.0, 1.0 - cos_i ** 2)
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin_t2))
    rs, rp = fresnel_r(cos_i, cos_t, n_i, n_t)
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


def _wall_basis(d_out, nz):
    """The front wall's (p, s) basis for light leaving along d_out: s = n_wall x d_out, p = s x d_out."""
    s_ax = np.cross(nz, d_out)
    small = np.linalg.norm(s_ax, axis=-1) < 1e-9       # the ray along the wall normal: any plane
    s_ax[small] = np.cross(d_out[small], [1.0, 0.0, 0.0])
    s_ax = _unit(s_ax)
    return s_ax, np.cross(s_ax, d_out)


def _through_front_wall(S0, Sp, Up, d_out, s_ax, nz, up, water_ior, glass_ior, air_ior):
    """Stokes (S0, Q, U) in the wall's (p, s) basis in the water -> (n, 3) S0, S1, S2 in the camera frame:
    Fresnel transmission in (p, s), then the air direction and the camera's Stokes frame."""
    cos_w = np.clip(np.sum(d_out * nz, axis=-1), 0.0, 1.0)
    ma, mb, mc = wall_mueller(cos_w, water_ior, glass_ior, air_ior)
    S0, Sp, Up = ma * S0 + mb * Sp, mb * S0 + ma * Sp, mc * Up
    tang = d_out - cos_w[:, None] * nz
    d_air = tang * (water_ior / air_ior)
    d_air = d_air + np.sqrt(np.maximum(0.0, 1.0 - np.sum(d_air ** 2, -1)))[:, None] * nz
    p_a = np.cross(s_ax, d_air)
    x_cam = _unit(np.cross(-d_air, up))
    c2, s2 = _cos_sin_2phi(d_air, p_a, x_cam)
    return np.stack([S0, Sp * c2 + Up * s2, -Sp * s2 + Up * c2], axis=-1)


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
        d_out = -w
        s_ax, p_w = _wall_basis(d_out, nz)
        na, nb = np.sum(v * s_ax, axis=-1), -np.sum(v * p_w, axis=-1)
        n2 = na * na + nb * nb
        c2 = np.divide(na * na - nb * nb, n2, out=np.ones_like(n2), where=n2 > 1e-24)
        s2 = np.divide(2.0 * na * nb, n2, out=np.zeros_like(n2), where=n2 > 1e-24)
        Sp, Up = -c2 * Q, -s2 * Q
        idx = np.arange(sl.start, sl.stop)[ok]
        out[idx, :3] = _through_front_wall(S0, Sp, Up, d_out, s_ax, nz, up, water_ior, glass_ior, air_ior)
    out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    return out.reshape(los.shape + (4,))


# ----------------------------------------------------------------------------------------------
# Eq. 1 for the rig's own lights: uniform environment, ceiling panel and backdrop outside the tank
#
# I_source of Eq. 1 becomes the incident Stokes radiance L_in(x, w) at each line-of-sight node x from
# every direction w on the sphere, and b(theta) the full Mie matrix (Bohren & Huffman 1983, eq. 4.77):
#
#   S(pixel) = T_wall  integral_0^L ds  integral_4pi dw  sigma_s F(theta) exp(-sigma_t (s + R(x, w))) L_in(x, w),
#
# R = the in-water distance from x back to where the light entered the water (TIR legs included).
# L_in is traced backwards from x along w to the inner wall it meets (a box: closed form). There the
# glass slab is one incoherent interface water|glass|air with the slab's internal reflections summed
# as a geometric series (per s and p power: T = T1 T2 / (1 - R1 R2), R = R1 + T1^2 R2 / (1 - R1 R2);
# Fresnel's equations, Born & Wolf sect. 1.5.3; Snell's law n_w sin = n_g sin = n_a sin). Where the
# light can leave (n_w sin theta_w < n_a) the outside radiance L_out seen along the exit ray enters
# with T and the factor (n_w / n_a)^2 (L / n^2 invariant); the reflected part (weight R, or 1 under
# total internal reflection) continues along the mirrored direction as a new branch, cut when its
# weight falls below ``cut``. Directions whose every component is below cos(theta_c) are trapped by
# TIR on all six faces and get no outside light at all.
# Outside (air): the backdrop (its radiance tabulated on its plane, :class:`RigLights`), else the
# environment, plus the ceiling panel where the exit ray crosses it (a null-BSDF emitter adds its
# radiance to what lies behind it).

WATER_DIR_NODES = 1024
CAP_FRACTION = 0.4


@dataclass(frozen=True)
class RigLights:
    """The rig's lights and tank geometry as the evaluator sees them (world frame, metres).

    ``backdrop_radiance``: (n_y, n_x) S0 leaving the backdrop towards the tank, on the pixel centres of
    a regular grid over [-backdrop_half_m, backdrop_half_m]^2 in (x, y), row 0 at +y. Treated as
    unpolarized and independent of direction (measured along the normal: :func:`measure_backdrop`)."""
    inner_half_m: tuple
    wall_thickness_m: float
    water_ior: float
    glass_ior: float
    air_ior: float
    env_radiance: float
    panel_radiance: float
    panel_height_m: float
    panel_half_m: float
    backdrop_z_m: float
    backdrop_half_m: float
    backdrop_radiance: np.ndarray

    def backdrop_lookup(self, x, y):
        """Bilinear lookup of the backdrop table at world (x, y), clamped at the edge pixel centres."""
        tab = np.asarray(self.backdrop_radiance, float)
        ny, nx = tab.shape
        h = self.backdrop_half_m
        fx = np.clip((x + h) / (2 * h) * nx - 0.5, 0.0, nx - 1.0)
        fy = np.clip((h - y) / (2 * h) * ny - 0.5, 0.0, ny - 1.0)
        ix = np.minimum(fx.astype(np.int64), max(nx - 2, 0))
        iy = np.minimum(fy.astype(np.int64), max(ny - 2, 0))
        ax, ay = fx - ix, fy - iy
        jx, jy = np.minimum(ix + 1, nx - 1), np.minimum(iy + 1, ny - 1)
        top = tab[iy, ix] * (1 - ax) + tab[iy, jx] * ax
        bot = tab[jy, ix] * (1 - ax) + tab[jy, jx] * ax
        return top * (1 - ay) + bot * ay

    def outside(self, p, d):
        """Radiance seen from the outer glass face at ``p`` along the air direction ``d`` (unit)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            t_b = np.where(d[:, 2] < 0, (self.backdrop_z_m - p[:, 2]) / d[:, 2], np.inf)
            t_p = np.where(d[:, 1] > 0, (self.panel_height_m - p[:, 1]) / d[:, 1], np.inf)
        hit_b = np.isfinite(t_b)
        tb = np.where(hit_b, t_b, 0.0)
        bx, by = p[:, 0] + tb * d[:, 0], p[:, 1] + tb * d[:, 1]
        hit_b &= (np.abs(bx) <= self.backdrop_half_m) & (np.abs(by) <= self.backdrop_half_m)
        L = np.where(hit_b, self.backdrop_lookup(bx, by), self.env_radiance)
        if self.panel_radiance > 0:
            hit_p = np.isfinite(t_p) & (t_p < np.where(hit_b, t_b, np.inf))
            tp = np.where(hit_p, t_p, 0.0)
            px, pz = p[:, 0] + tp * d[:, 0], p[:, 2] + tp * d[:, 2]
            hit_p &= (np.abs(px) <= self.panel_half_m) & (np.abs(pz) <= self.panel_half_m)
            L = L + np.where(hit_p, self.panel_radiance, 0.0)
        return L


def fresnel_amplitudes(cos_i, n_i, n_t):
    """Complex Fresnel amplitudes (r_s, r_p) (:func:`fresnel_r`) and cos of the refracted angle,
    complex beyond the critical angle."""
    sin_t2 = (n_i / n_t) ** 2 * (1.0 - cos_i ** 2)
    cos_t = np.sqrt((1.0 - sin_t2).astype(complex))
    cos_t = np.where(cos_t.imag < 0, -cos_t, cos_t)
    rs, rp = fresnel_r(cos_i, cos_t, n_i, n_t)
    return rs, rp, cos_t


def slab_fresnel(cos_w, water_ior, glass_ior, air_ior):
    """The wall as seen from the water at cos(angle) ``cos_w``: power transmittances (T_s, T_p) into the
    air, the reflection's (R_s, R_p) and complex z = the U/V block's r_s r_p^* (incoherent sums over the
    slab's internal reflections), and a TIR mask. T = 0 and R = 1 under total internal reflection."""
    r1s, r1p, cos_g = fresnel_amplitudes(cos_w, water_ior, glass_ior)
    cg = np.real(cos_g)
    r2s, r2p, _ = fresnel_amplitudes(cg, glass_ior, air_ior)
    R1s, R1p = np.abs(r1s) ** 2, np.abs(r1p) ** 2
    R2s, R2p = np.abs(r2s) ** 2, np.abs(r2p) ** 2
    tir = (water_ior / air_ior) ** 2 * (1.0 - cos_w ** 2) >= 1.0
    R2s, R2p = np.where(tir, 1.0, R2s), np.where(tir, 1.0, R2p)
    T1s, T1p = 1.0 - R1s, 1.0 - R1p
    Ts = np.where(tir, 0.0, T1s * (1.0 - R2s) / (1.0 - R1s * R2s))
    Tp = np.where(tir, 0.0, T1p * (1.0 - R2p) / (1.0 - R1p * R2p))
    Rs = R1s + T1s * T1s * R2s / (1.0 - R1s * R2s)
    Rp = R1p + T1p * T1p * R2p / (1.0 - R1p * R2p)
    z1 = r1s * np.conj(r1p)
    z2 = r2s * np.conj(r2p)
    z = z1 + T1s * T1p * z2 / (1.0 - z1 * z2)
    return Ts, Tp, Rs, Rp, z, tir, cg


def _perp_axis(n, d):
    """unit(n x d), with a fallback perpendicular to d where n is parallel to d."""
    a = np.cross(n, d)
    bad = np.linalg.norm(a, axis=-1) < 1e-9
    if np.any(bad):
        alt = np.where(np.abs(d[bad, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        a[bad] = np.cross(alt, d[bad])
    return _unit(a)


def _rotate_columns(P, c, s):
    """P @ R(c, s), R = [[1,0,0,0],[0,c,s,0],[0,-s,c,0],[0,0,0,1]] (Stokes basis rotation)."""
    p1, p2 = P[:, :, 1].copy(), P[:, :, 2]
    P[:, :, 1] = c[:, None] * p1 - s[:, None] * p2
    P[:, :, 2] = s[:, None] * p1 + c[:, None] * p2
    return P


def incident_stokes(x, w, x_axis, lights: RigLights, *, cut: float = 5e-3, max_faces: int = 12):
    """L_in(x, w) traced backwards: leaves (owner, R_m, stokes[4]) with the Stokes vector of the light
    arriving at x along -w in the basis (x_axis, (-w) x x_axis), and R_m its in-water distance.
    Every branch reaching the air is one leaf (the attenuation is applied by the caller, per leaf,
    because it is spectral)."""
    h = np.asarray(lights.inner_half_m, float)
    nw, ng, na = lights.water_ior, lights.glass_ior, lights.air_ior
    m = len(x)
    owner = np.arange(m)
    pos, dirw, e = x.copy(), w.copy(), x_axis.copy()
    dist = np.zeros(m)
    P = np.zeros((m, 4, 4))
    P[:, 0, 0] = P[:, 1, 1] = P[:, 2, 2] = P[:, 3, 3] = 1.0
    cos_crit = np.sqrt(max(0.0, 1.0 - (na / nw) ** 2))
    keep = np.max(np.abs(dirw), axis=1) > cos_crit          # the rest is trapped by TIR on all faces
    out_o, out_r, out_s = [], [], []
    for _ in range(max_faces):
        owner, pos, dirw, e, dist, P = owner[keep], pos[keep], dirw[keep], e[keep], dist[keep], P[keep]
        if not len(owner):
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            tt = np.where(dirw != 0, (np.sign(dirw) * h - pos) / dirw, np.inf)
        ax = np.argmin(tt, axis=1)
        rows = np.arange(len(owner))
        t_hit = np.maximum(tt[rows, ax], 0.0)
        q = pos + t_hit[:, None] * dirw
        dist = dist + t_hit
        nrm = np.zeros_like(dirw)
        nrm[rows, ax] = np.sign(dirw[rows, ax])                 # outward normal of the face hit
        cos_w = np.abs(dirw[rows, ax])
        d = -dirw                                                # the light's direction, towards x
        s_ax = _perp_axis(nrm, d)
        c2, s2 = _cos_sin_2phi(d, s_ax, e)
        P = _rotate_columns(P, c2, s2)                           # now P takes s-basis Stokes to x's
        Ts, Tp, Rs, Rp, z, tir, cos_g = slab_fresnel(cos_w, nw, ng, na)
        tr = ~tir
        if np.any(tr):
            # the exit ray: through the glass (lateral shift) into the air (Snell)
            tang = dirw[tr] - cos_w[tr, None] * nrm[tr]
            cg = cos_g[tr]
            p_out = q[tr] + (tang * (nw / ng) + cg[:, None] * nrm[tr]) * (lights.wall_thickness_m / cg)[:, None]
            d_air = tang * (nw / na)
            d_air = d_air + np.sqrt(np.maximum(0.0, 1.0 - np.sum(d_air ** 2, -1)))[:, None] * nrm[tr]
            L = lights.outside(p_out, d_air) * (nw / na) ** 2
            a, b = 0.5 * (Ts[tr] + Tp[tr]) * L, 0.5 * (Ts[tr] - Tp[tr]) * L
            out_o.append(owner[tr])
            out_r.append(dist[tr])
            out_s.append(P[tr, :, 0] * a[:, None] + P[tr, :, 1] * b[:, None])
        # the reflected branch (Q = I_s - I_p in the s basis): P @ M_R
        ar, br = 0.5 * (Rs + Rp), 0.5 * (Rs - Rp)
        p0, p1, p2, p3 = (P[:, :, k].copy() for k in range(4))
        P[:, :, 0] = ar[:, None] * p0 + br[:, None] * p1
        P[:, :, 1] = br[:, None] * p0 + ar[:, None] * p1
        P[:, :, 2] = z.real[:, None] * p2 - z.imag[:, None] * p3
        P[:, :, 3] = z.imag[:, None] * p2 + z.real[:, None] * p3
        dirw = dirw.copy()
        dirw[rows, ax] = -dirw[rows, ax]                         # mirrored about the face
        pos, e = q, s_ax
        keep = np.hypot(P[:, 0, 0], P[:, 0, 1]) > cut
    if not out_o:
        return np.zeros(0, int), np.zeros(0), np.zeros((0, 4))
    return np.concatenate(out_o), np.concatenate(out_r), np.concatenate(out_s)


def direction_strata(n_dirs: int, cos_split: float, cap_fraction: float = CAP_FRACTION):
    """Two strata of the sphere about +y: the cap mu_y > ``cos_split`` (the directions that can leave
    through the top wall towards the ceiling panel) and the rest, with ``cap_fraction`` of the
    directions in the cap. Returns [(mu_lo, mu_hi, n), ...]; each stratum is covered by a Fibonacci
    lattice, d_omega = 2 pi (mu_hi - mu_lo) / n per direction."""
    n_cap = max(1, int(round(n_dirs * cap_fraction)))
    return [(float(cos_split), 1.0, n_cap), (-1.0, float(cos_split), max(1, int(n_dirs) - n_cap))]


def _lattice(strata, offsets):
    """Directions (n_p, n, 3) and solid angles (n,) of the strata's Fibonacci lattices, each pair
    with its own random shift (u1, u2) of the lattice (Cranley-Patterson rotation: unbiased)."""
    golden = 0.5 * (np.sqrt(5.0) - 1.0)
    dirs, dom = [], []
    for lo, hi, n in strata:
        i = np.arange(n)
        mu = lo + (hi - lo) * ((i[None, :] + offsets[:, :1]) / n)
        phi = 2.0 * np.pi * ((i[None, :] * golden + offsets[:, 1:2]) % 1.0)
        r = np.sqrt(np.maximum(0.0, 1.0 - mu * mu))
        dirs.append(np.stack([r * np.cos(phi), mu, r * np.sin(phi)], axis=-1))
        dom.append(np.full(n, 2.0 * np.pi * (hi - lo) / n))
    return np.concatenate(dirs, axis=1), np.concatenate(dom)


def evaluate_rig(los: LineOfSight, lights: RigLights, kernel: SpectralKernel, *, camera_up=(0.0, 1.0, 0.0),
                 wall_normal=(0.0, 0.0, 1.0), nodes: int = 8, n_dirs: int = WATER_DIR_NODES, seed: int = 0,
                 cut: float = 5e-3, chunk_rays: int = 1 << 16) -> np.ndarray:
    """Eq. 1 with the rig's own lights: (H, W, 4) grayscale S0, S1, S2, S3 (= 0) in the camera frame.

    ``kernel`` must be ``full`` (s33, s34: the incident light is polarized by the walls) with x_m
    reaching the longest branch kept. Quadrature: ``nodes`` Gauss-Legendre nodes along each line of
    sight, and at each node ``n_dirs`` directions in two strata (:func:`direction_strata`: the cap
    that sees the ceiling panel gets more), each a Fibonacci lattice with a random shift per node
    (so the panel's and backdrop's edges do not alias across nodes and pixels)."""
    if kernel.g33 is None:
        raise ValueError("evaluate_rig needs a full kernel (SpectralKernel.build(..., full=True))")
    n_pix = los.path_m.size
    out = np.zeros((n_pix, 4))
    t, wq = np.polynomial.legendre.leggauss(int(nodes))
    t, wq = 0.5 * (t + 1.0), 0.5 * wq
    strata = direction_strata(n_dirs, np.sqrt(max(0.0, 1.0 - (lights.air_ior / lights.water_ior) ** 2)))
    n_d = sum(k for _, _, k in strata)
    nz = np.asarray(wall_normal, float)
    up = np.asarray(camera_up, float)
    rng = np.random.default_rng(seed)
    pix = np.flatnonzero(los.path_m > 0)
    pair_pix = np.repeat(pix, len(t))                      # (pixel, node) pairs
    pair_s = los.path_m[pair_pix] * np.tile(t, len(pix))
    pair_w = los.path_m[pair_pix] * np.tile(wq, len(pix))
    acc = np.zeros((n_pix, 3))                              # S0, Q, U in the wall's (p, s) basis
    step = max(1, int(chunk_rays) // n_d)
    for a in range(0, len(pair_pix), step):
        pp, ps, pw = pair_pix[a:a + step], pair_s[a:a + step], pair_w[a:a + step]
        n_p = len(pp)
        dirs, d_omega = _lattice(strata, rng.random((n_p, 2)))
        dirs = dirs.reshape(-1, 3)
        ray_pair = np.repeat(np.arange(n_p), n_d)
        ray_dom = np.tile(d_omega, n_p)
        los_d = los.dir[pp][ray_pair]
        xpos = los.entry_m[pp][ray_pair] + ps[ray_pair, None] * los_d
        d_in, d_out = -dirs, -los_d
        mu = np.clip(np.sum(d_in * d_out, -1), -1.0, 1.0)
        n_sc = _perp_axis(d_in, d_out)                     # scattering plane normal d_in x d_out
        x_in, x_out = np.cross(n_sc, d_in), np.cross(n_sc, d_out)
        s_ax, p_w = _wall_basis(d_out, nz)
        c_o, s_o = _cos_sin_2phi(d_out, x_out, p_w)
        own, r_m, S = incident_stokes(xpos, dirs, x_in, lights, cut=cut)
        g11, g12, g33, g34 = kernel(mu[own], ps[ray_pair[own]] + r_m)
        I = g11 * S[:, 0] + g12 * S[:, 1]
        Q = g12 * S[:, 0] + g11 * S[:, 1]
        U = g33 * S[:, 2] + g34 * S[:, 3]
        c, s = c_o[own], s_o[own]
        wgt = pw[ray_pair[own]] * ray_dom[own]
        tgt = pp[ray_pair[own]]
        acc[:, 0] += np.bincount(tgt, I * wgt, n_pix)
        acc[:, 1] += np.bincount(tgt, (c * Q + s * U) * wgt, n_pix)
        acc[:, 2] += np.bincount(tgt, (-s * Q + c * U) * wgt, n_pix)
    d_out = -los.dir[pix]
    s_ax, _ = _wall_basis(d_out, nz)
    out[pix, :3] = _through_front_wall(acc[pix, 0], acc[pix, 1], acc[pix, 2], d_out, s_ax, nz, up,
                                       lights.water_ior, lights.glass_ior, lights.air_ior)
    out = np.nan_to_num(out, nan=0.0, posinf=0.0, neginf=0.0)
    return out.reshape(los.shape + (4,))
