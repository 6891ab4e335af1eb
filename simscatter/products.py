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


#: the keys :func:`mat_arrays` writes, one row per line of the table in docs/output-formats.md
#: (keys, space-separated; shape and dtype; definition, Markdown); the separated images' row is
#: :data:`simscatter.separation.MAT_TABLE`. ``make docs`` writes the table from these and refuses a
#: key written and not here, or here and not written (simscatter/_docs.py)
MAT_TABLE = (
    ("images", "H x W x 4 float32",
     "the four polarizer images: gain x I_t through the micro-polarizers, sensor noise and quantization "
     "(`camera`), clipped to [0, 1]"),
    ("CleanWater", "H x W x 4 float32", "the same view in clean water (the sample's k = 0), same seed and gain"),
    ("I_Normal_gt", "H x W x 3 uint8",
     "ground-truth normal, camera frame, round((n + 1) / 2 x 255), 0 off the mask"),
    ("mask", "H x W logical",
     "the object's pixels (read back as 0/1, which the authors' crop rule `mask.sum() / 65536 > 0.5` needs)"),
    ("P", "H x W x 5 float32", "mean brightness S0/2, cos 2AoP, sin 2AoP, DoP, unpolarized part (1 - DoP) S0/2"),
    ("AoLP", "H x W float32",
     "angle of linear polarization / pi, in [0, 1) (the authors' `loss_aolp` multiplies it by pi)"),
    ("AoLP_rad", "H x W float32", "the same in radians, [0, pi), counter-clockwise from image right"),
    ("DoLP", "H x W float32", "degree of linear polarization, [0, 1]"),
    ("IrawD", "H x W float32",
     "unpolarized part of the mean brightness M = (I0 + I45 + I90 + I135) / 4: (1 - DoLP) M = P[..., 4] (= I_min)"),
    ("IrawS", "H x W float32", "polarized part: DoLP M (= (I_max - I_min) / 2); IrawD + IrawS = P[..., 0]"),
    ("Diffuse", "H x W x 3 float32",
     "unit normal (camera frame) from the diffuse DoP model (Atkinson & Hancock 2006, Eq. 3), n = material ior / "
     "water ior, azimuth = AoP"),
    ("Specular1 Specular2", "H x W x 3 float32",
     "the two normals of the specular DoP model (Eq. 4), zenith below / above Brewster's angle, azimuth = AoP + 90 "
     "deg"),
    ("enhanced_images", "H x W x 4 float32",
     "the loader needs it: the raw images, or a method's output after `evaluate --enhance M`"),
    ("depth", "H x W float32", "camera-frame z distance to the surface [m], 0 off the mask"),
)
