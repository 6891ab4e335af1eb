"""The oracle's truth maps and their file: the true direct transmission t and backscatter B of a
sample. They are computed by :mod:`simscatter.simulate.truth` (renders) and applied by the
evaluation's ``oracle`` method (:func:`simscatter.descatter.methods.oracle_restore`); this module
holds them and reads and writes the file.

Image model (Schechner & Karpel 2005): I_t = J_t t + B_t per polarizer angle t.

- ``t`` (H, W): the sensor-response-weighted direct transmission along each pixel's water path,
  t = sum_l R(l) exp(-sigma_t(l) L) / sum_l R(l), L = the ground truth's ``water_path_m`` (the
  camera ray's length in water to the object). Exact for the direct light of a grey object under
  spectrally flat light (the rig's lights are flat); for a coloured object it is an approximation
  (the true weight would be R times the object's radiance spectrum). ``t_clean`` is the same for
  clean water (its own absorption): CleanWater = J t_clean, so the oracle's target is
  J t_clean = (I - B) t_clean / t.
- ``B`` (H, W, 4): the four angle images of the same scene (same spec, seed, spp, medium, gain)
  rendered with the object a perfect absorber (a ``pplastic`` with diffuse and specular reflectance
  0: it reflects nothing), noise off. Every photon that reaches the camera then never touched the
  object: on the mask exactly the veiling light in front of it; off the mask what the medium and
  the backdrop give, which the sample's images also hold, less the object's light scattered in
  the water (tests/test_descatter_truth.py measures how close). Clean water's own backscatter is
  taken as 0 (pure water's scattering is ~1e-3 /m).
- ``t_object`` (H, W): the transmission of the object's own light to the camera *with* what the
  medium scatters forward into the same pixel, relative to clean water: E_turbid / E_clean, two
  renders of the scene with the lights off and the object a uniform Lambertian emitter (black BSDF).
  The emulsion scatters mostly forward (g ~ 0.7), so I - B is J t_object, well above J t (1.2x at
  30 ml, 1.5x at 60 ml in the default rig): the oracle divides by t_object. What it cannot undo is
  the dimmer light *reaching* the object through the emulsion.

Under a denoising quality preset (``render.denoise``) the renders behind B and t_object go through
the same denoiser as the sample: at 16 spp undenoised maps left the oracle's restore below the raw
image (in-mask PSNR 15.8 dB against raw 19.5 dB, vase at 256x214, 30 and 60 ml); denoised, 23.7 dB.
They then carry the denoiser's bias (BENCHMARKS.md, "Quality").

Stored per sample as ``MuS-Polar3D_Truth/<name>.npz`` (t, t_clean, B, mask: float32/bool), next to
the dataset's folders so the authors' loaders never see it; written atomically and byte-identically
(fixed zip timestamps).
"""
from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TRUTH_DIR = "MuS-Polar3D_Truth"


@dataclass(frozen=True)
class TruthMaps:
    t: np.ndarray         # (H, W) float32 direct transmission at the sample's dose
    t_clean: np.ndarray   # (H, W) float32 the same in clean water
    B: np.ndarray         # (H, W, 4) float32 backscatter per polarizer angle (image units)
    mask: np.ndarray      # (H, W) bool, where t and B describe the object's line of sight
    t_object: np.ndarray | None = None  # (H, W) float32 direct + forward-scattered, relative to clean water


def truth_path(dataset_dir: str | Path, name: str) -> Path:
    return Path(dataset_dir) / TRUTH_DIR / f"{name}.npz"


def truth_bytes(maps: TruthMaps) -> bytes:
    """The .npz as bytes: an uncompressed zip of .npy arrays with fixed timestamps (np.load reads it)."""
    arrays = {"t": maps.t.astype(np.float32), "t_clean": maps.t_clean.astype(np.float32),
              "B": maps.B.astype(np.float32), "mask": maps.mask.astype(bool)}
    if maps.t_object is not None:
        arrays["t_object"] = maps.t_object.astype(np.float32)
    for k, v in arrays.items():
        if v.dtype.kind == "f" and not np.isfinite(v).all():
            raise ValueError(f"non-finite values in truth map '{k}'; refusing to write")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as z:
        for k, v in arrays.items():
            b = io.BytesIO()
            np.lib.format.write_array(b, np.ascontiguousarray(v), allow_pickle=False)
            z.writestr(zipfile.ZipInfo(f"{k}.npy", date_time=(1980, 1, 1, 0, 0, 0)), b.getvalue())
    return buf.getvalue()


def write_truth(dataset_dir: str | Path, name: str, maps: TruthMaps) -> Path:
    """Write ``MuS-Polar3D_Truth/<name>.npz`` atomically (temp file + rename)."""
    from .._atomic import atomic_write
    return atomic_write(truth_path(dataset_dir, name), truth_bytes(maps))


def read_truth(path: str | Path) -> TruthMaps:
    with np.load(path, allow_pickle=False) as z:
        return TruthMaps(t=z["t"], t_clean=z["t_clean"], B=z["B"], mask=z["mask"].astype(bool),
                         t_object=z["t_object"] if "t_object" in z.files else None)
