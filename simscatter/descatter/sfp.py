"""Physics shape from polarization: normals from the four angle images (diffuse model).

- Zenith from the degree of polarization with the diffuse Fresnel model of Atkinson & Hancock,
  IEEE TIP 15(6) 2006, Eq. 3:

      rho_d(theta; n) = (n - 1/n)^2 sin^2 theta
                        / (2 + 2 n^2 - (n + 1/n)^2 sin^2 theta + 4 cos theta sqrt(n^2 - sin^2 theta)),

  with n the RELATIVE index of the object to the medium it sits in: n_object / n_water underwater
  (1.52 / 1.3347 = 1.139 for resin), where the diffuse DoP is ~5x weaker than in air. rho_d rises
  monotonically from 0 at theta = 0 to its maximum at 90 deg, so it is inverted by interpolation
  on a fine table; a DoP above the maximum gives 90 deg.
- Azimuth from the angle of polarization: diffusely reflected light is polarized parallel to the
  plane of emission, so the normal's image-plane direction is the AoP modulo 180 deg.
- The 180-deg ambiguity is resolved with a convexity prior: of the two candidates, the one pointing
  away from the object mask's centroid (positive dot product with the pixel's offset from it).
- Orthographic approximation: the viewing direction is the optical axis (+z) at every pixel (the
  camera is a narrow pinhole behind a flat wall; the refraction of the rays at the wall is ignored).
- Frame: camera frame x right, y up (image rows go down), z towards the camera; AoP counter-clockwise
  from image right (simscatter.polar), so n = (sin th cos az, sin th sin az, cos th).
"""
from __future__ import annotations

import numpy as np

from .. import polar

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


def normals_from_polarization(images: np.ndarray, mask: np.ndarray, n_relative: float) -> np.ndarray:
    """(H, W, 4) I0, I45, I90, I135 + mask -> (H, W, 3) unit normals in the camera frame (0 off the mask)."""
    m = np.asarray(mask, bool)
    s = polar.stokes_from_images(np.asarray(images, np.float64))
    theta = zenith_from_dop(polar.dolp(s), n_relative)
    phi = polar.aolp(s)
    h, w = m.shape
    rows, cols = np.mgrid[0:h, 0:w]
    if m.any():
        cy, cx = rows[m].mean(), cols[m].mean()
    else:
        cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
    ox, oy = cols - cx, -(rows - cy)           # outward offset, image y up
    flip = (np.cos(phi) * ox + np.sin(phi) * oy) < 0
    az = np.where(flip, phi + np.pi, phi)
    n = np.stack([np.sin(theta) * np.cos(az), np.sin(theta) * np.sin(az), np.cos(theta)], axis=-1)
    return np.where(m[..., None], n, 0.0)


def sfp_predictor(images: np.ndarray, meta: dict) -> np.ndarray:
    """The built-in normal predictor's signature: (images, meta) -> normals."""
    return normals_from_polarization(images, meta["mask"], relative_ior(meta.get("sidecar")))


PREDICTORS = {"sfp": sfp_predictor}
