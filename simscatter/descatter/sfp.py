"""Physics shape from polarization: normals from the four angle images (diffuse model).

- Zenith from the degree of polarization by inverting the diffuse DoP model of Atkinson & Hancock
  (IEEE TIP 15(6) 2006, Eq. 3) with the object's index relative to the water: the same model and
  inversion as the stored ``Diffuse`` prior (:mod:`simscatter.priors`, where the model is written out).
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
from ..priors import relative_ior, zenith_from_dop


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
