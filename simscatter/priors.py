"""Polarization priors stored with every sample for the networks that take them as extra input.

The MuS-Polar3D training code of UD-SfPNet and Mamba-SfP stacks ``IrawD`` and ``IrawS`` (H x W) with
the four images, cos/sin 2AoP and DoP; variants of it read ``Diffuse``, ``Specular1`` and
``Specular2`` (H x W x 3), the physics-based normal priors of Ba et al., "Deep Shape from
Polarization", ECCV 2020. Their exact definitions are not published; the ones here are:

- Intensity split of the mean brightness M = (I0 + I45 + I90 + I135) / 4 = P[..., 0] (= S0 / 2
  for images that obey I0 + I90 = I45 + I135), in the images' units:

      IrawD = (1 - DoP) M        unpolarized part  (= (S0 - |S_lin|) / 2 = I_min)
      IrawS = DoP M              polarized part    (= |S_lin| / 2 = (I_max - I_min) / 2)

  so IrawD + IrawS = P[..., 0] and IrawD = P[..., 4] exactly; |S_lin| = sqrt(S1^2 + S2^2), DoP
  from S0 = I0 + I90, S1 = I0 - I90, S2 = I45 - I135 (simscatter.polar).
  Specular reflection off a dielectric is strongly polarized and diffuse reflection weakly, so the
  two are the usual polarization-based proxies of the diffuse and the specular intensity.
- Normal priors: unit vectors in the camera frame (x right, y up, z towards the camera), float32 in
  [-1, 1], computed at every pixel from the measured DoP and AoP (no mask, no disambiguation:
  the image-plane direction has a 180-deg ambiguity that these priors leave to the network, as Ba et
  al. do). n = (sin t cos a, sin t sin a, cos t) with zenith t and azimuth a:

  * ``Diffuse``: t inverts the diffuse DoP model (:func:`rho_diffuse`, :func:`zenith_from_dop`),
    a = AoP (diffuse light is
    polarized in the plane of emission); a DoP above the model's maximum gives t = 90 deg.
  * ``Specular1`` / ``Specular2``: the two zeniths of the specular DoP model
    rho_s(t; n) = 2 sin^2 t cos t sqrt(n^2 - sin^2 t) / (n^2 - sin^2 t - n^2 sin^2 t + 2 sin^4 t)
    (Atkinson & Hancock 2006, Eq. 4), which rises from 0 to 1 at Brewster's angle atan(n) and falls
    back to 0 at 90 deg: Specular1 below Brewster's angle, Specular2 above; a = AoP + 90 deg
    (specular light is polarized perpendicular to the plane of incidence), taken modulo 180 deg.

  n_rel is the object's index relative to the water (material.ior / tank.water_ior; :func:`relative_ior`).

The two DoP models (Atkinson & Hancock, "Recovery of surface orientation from diffuse polarization",
IEEE TIP 15(6) 2006, Eqs. 3 and 4), with n the RELATIVE index of the object to the medium it sits in
(n_object / n_water underwater: 1.52 / 1.3347 = 1.139 for resin, where the diffuse DoP is ~5x weaker
than in air):

    rho_d(t; n) = (n - 1/n)^2 sin^2 t / (2 + 2 n^2 - (n + 1/n)^2 sin^2 t + 4 cos t sqrt(n^2 - sin^2 t))

rises monotonically from 0 at t = 0 to its maximum at 90 deg, so it is inverted by interpolation on a
fine table (a DoP above the maximum gives 90 deg); rho_s is given above. The shape-from-polarization
predictor of the evaluation suite (:mod:`simscatter.descatter.sfp`) uses the same models.
"""
from __future__ import annotations

import numpy as np

from . import polar
_TABLE = 8193
DEFAULT_RELATIVE_IOR = 1.5 / 1.333  # when a sample has no sidecar: a typical resin/glaze in water


def rho_diffuse(zenith_rad: np.ndarray, n: float) -> np.ndarray:
    """Atkinson & Hancock's diffuse DoP for zenith angle(s) [rad] and relative index n."""
    th = np.asarray(zenith_rad, np.float64)
    s2 = np.sin(th) ** 2
    num = (n - 1.0 / n) ** 2 * s2
    den = 2.0 + 2.0 * n * n - (n + 1.0 / n) ** 2 * s2 + 4.0 * np.cos(th) * np.sqrt(n * n - s2)
    return num / den


def zenith_from_dop(dop: np.ndarray, n: float, samples: int = 4097) -> np.ndarray:
    """Invert rho_d on [0, 90 deg]: zenith [rad] per DoP value (clipped to the model's range)."""
    if not (np.isfinite(n) and n > 1.0):
        raise ValueError(f"relative index n = {n} must be > 1 (diffuse polarization needs n != 1)")
    th = np.linspace(0.0, 0.5 * np.pi, samples)
    rho = rho_diffuse(th, n)
    return np.interp(np.clip(np.asarray(dop, np.float64), 0.0, rho[-1]), rho, th)


def relative_ior(sidecar: dict | None) -> float:
    """n_object / n_water from a sample's sidecar (material.ior, scene.tank.water_ior)."""
    if not sidecar:
        return DEFAULT_RELATIVE_IOR
    return float(sidecar["material"]["ior"]) / float(sidecar["scene"]["tank"]["water_ior"])


def intensity_split(images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 4) I0, I45, I90, I135 -> (IrawD, IrawS), each (H, W), in the images' units."""
    imgs = np.asarray(images, np.float64)
    p = polar.dolp(polar.stokes_from_images(imgs))
    mean = imgs.mean(axis=-1)
    return (1.0 - p) * mean, p * mean


def rho_specular(zenith_rad: np.ndarray, n: float) -> np.ndarray:
    """Specular DoP of a dielectric of relative index n for zenith angle(s) [rad]."""
    th = np.asarray(zenith_rad, np.float64)
    s2 = np.sin(th) ** 2
    num = 2.0 * s2 * np.cos(th) * np.sqrt(n * n - s2)
    den = n * n - s2 - n * n * s2 + 2.0 * s2 * s2
    return num / den


def specular_zeniths(dop: np.ndarray, n: float) -> tuple[np.ndarray, np.ndarray]:
    """The two zeniths [rad] with rho_s = DoP: (below Brewster's angle, above it)."""
    if not (np.isfinite(n) and n > 1.0):
        raise ValueError(f"relative index n = {n} must be > 1")
    brewster = np.arctan(n)
    d = np.clip(np.asarray(dop, np.float64), 0.0, 1.0)
    lo = np.linspace(0.0, brewster, _TABLE)
    hi = np.linspace(brewster, 0.5 * np.pi, _TABLE)
    r_lo = rho_specular(lo, n)
    r_hi = rho_specular(hi, n)
    r_lo[-1] = r_hi[0] = 1.0
    r_hi[-1] = 0.0
    t1 = np.interp(d, r_lo, lo)
    t2 = np.interp(d, r_hi[::-1], hi[::-1])
    return t1, t2


def _normal(zenith: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    st = np.sin(zenith)
    return np.stack([st * np.cos(azimuth), st * np.sin(azimuth), np.cos(zenith)], axis=-1)


def normal_priors(images: np.ndarray, n_relative: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(H, W, 4) images -> (Diffuse, Specular1, Specular2), each (H, W, 3) unit normals (camera frame)."""
    s = polar.stokes_from_images(np.asarray(images, np.float64))
    dop, aop = polar.dolp(s), polar.aolp(s)
    az_s = np.mod(aop + 0.5 * np.pi, np.pi)
    t1, t2 = specular_zeniths(dop, n_relative)
    return (_normal(zenith_from_dop(dop, n_relative, samples=_TABLE), aop),
            _normal(t1, az_s), _normal(t2, az_s))


#: what the sidecar says about the prior keys (conventions)
CONVENTIONS = {
    "IrawD": "unpolarized part of the mean brightness M = (I0 + I45 + I90 + I135) / 4: (1 - DoLP) M = P[..., 4] "
             "(= I_min when I0 + I90 = I45 + I135)",
    "IrawS": "polarized part of the mean brightness: DoLP M (= (I_max - I_min) / 2); IrawD + IrawS = P[..., 0]",
    "Diffuse": "unit normal (camera frame) from the diffuse DoP model (Atkinson & Hancock 2006 Eq. 3) "
               "with n = material.ior / tank.water_ior and azimuth = AoP; every pixel; 180-deg ambiguity kept",
    "Specular1": "unit normal from the specular DoP model (Atkinson & Hancock 2006 Eq. 4), zenith below "
                 "Brewster's angle atan(n), azimuth = AoP + 90 deg mod 180 deg",
    "Specular2": "as Specular1, the zenith above Brewster's angle",
    "AoLP": "angle of linear polarization / pi, in [0, 1) (the MuS-Polar3D code multiplies it by pi)",
    "AoLP_rad": "angle of linear polarization [rad] in [0, pi), counter-clockwise from image right",
    "DoLP": "degree of linear polarization in [0, 1]",
}
