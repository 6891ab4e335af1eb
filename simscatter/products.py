"""What a sample's ``.mat`` holds, computed from its capture: the images, the clean reference, the
ground truth in the dataset's encodings, and the products of the four images the authors' loaders
and the shape-from-polarization priors read (``P``, ``AoLP``, ``DoLP``, ``IrawD``/``IrawS``, the
Diffuse/Specular normal priors; definitions in docs/output-formats.md and :mod:`simscatter.priors`).
The writer (:mod:`simscatter.writers.mus_polar3d`) only serialises them."""
from __future__ import annotations

import numpy as np

from . import polar, priors


def normal_to_u8(normal_cam: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(n + 1) / 2 * 255 inside the mask, 0 outside."""
    enc = np.round((np.clip(normal_cam, -1.0, 1.0) + 1.0) * 0.5 * 255.0).astype(np.uint8)
    return np.where(mask[..., None], enc, 0).astype(np.uint8)


def mat_arrays(cap) -> dict[str, np.ndarray]:
    """{key: array} of a capture's ``.mat`` (``cap``: a :class:`simscatter.capture.Capture`); no
    NaN or Inf (ValueError otherwise)."""
    imgs = cap.images.astype(np.float32)
    s = polar.stokes_from_images(imgs.astype(np.float64))
    iraw_d, iraw_s = priors.intensity_split(imgs)
    diffuse, spec1, spec2 = priors.normal_priors(imgs, priors.relative_ior(cap.metadata))
    aolp_rad = polar.aolp(s)
    arrays = {
        "images": imgs,
        "CleanWater": cap.clean_images.astype(np.float32),
        "I_Normal_gt": normal_to_u8(cap.ground_truth.normal_cam, cap.ground_truth.mask),
        "mask": cap.ground_truth.mask.astype(bool),
        "P": polar.p_channels(imgs.astype(np.float64)).astype(np.float32),
        "AoLP": (aolp_rad / np.pi).astype(np.float32),  # in [0, 1): the MuS-Polar3D code multiplies by pi
        "AoLP_rad": aolp_rad.astype(np.float32),
        "DoLP": polar.dolp(s).astype(np.float32),
        "IrawD": iraw_d.astype(np.float32),
        "IrawS": iraw_s.astype(np.float32),
        "Diffuse": diffuse.astype(np.float32),
        "Specular1": spec1.astype(np.float32),
        "Specular2": spec2.astype(np.float32),
        "enhanced_images": imgs,  # the loader requires it; raw images unless a method is applied
        "depth": cap.ground_truth.depth_m.astype(np.float32),
    }
    if cap.separation:
        arrays.update({k: np.asarray(v, np.float32) for k, v in cap.separation.items()})
    for k, v in arrays.items():
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            raise ValueError(f"{cap.name}: non-finite values in '{k}'; refusing to write")
    return arrays
