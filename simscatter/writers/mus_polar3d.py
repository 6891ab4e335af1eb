"""The real MuS-Polar3D layout (as the authors' code in WangPuyun/MuS-Polar3D reads it), written atomically.

For a sample ``<Object>_<view>_<k>``::

    MuS-Polar3D_Pol/<name>/{0,45,90,135,mask,Normal_gt}.png
    MuS-Polar3D_Mat/<name>.mat    (MATLAB v5, compressed)
    MuS-Polar3D_Mat/<name>.json   (sidecar: everything needed to reproduce the sample)
    MuS-Polar3D_Raw/<Object>_<view>/{mask.png, Normal_gt.png, normal.exr}   (as the real Raw folder;
                                  the same bytes from every dose of the object-view; the raw mosaic
                                  <name>.bmp/.png beside them when camera.mosaic is on)
    MuS-Polar3D_EXR/<name>.exr    (with exr=True: Stokes S0-S3 before the sensor model, depth, normals;
                                  simscatter/writers/exr.py)

Everything is first written to a staging folder inside the output directory, then moved into place
(the .mat last); a failure removes the staging folder, so no half-written sample is ever left.
Output is byte-identical for identical inputs: no timestamps anywhere (the .mat header's
"Created on" text is fixed).

``cap`` below is a :class:`simscatter.capture.Capture`: the writer serialises its arrays
(:mod:`simscatter.products`) and metadata and imports nothing above the file formats (it runs no
capture).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
from pathlib import Path

import numpy as np
import scipy.io
from PIL import Image

from .. import polar
from ..products import mat_arrays, normal_to_u8  # noqa: F401 (normal_to_u8: re-exported)
from .._atomic import staging_dir
from . import exr as _exr

POL_DIR, MAT_DIR, RAW_DIR = "MuS-Polar3D_Pol", "MuS-Polar3D_Mat", "MuS-Polar3D_Raw"
EXR_DIR = "MuS-Polar3D_EXR"
#: the authors' training code takes random windows of this size [px] from each sample and keeps one
#: when its mask covers more than half of it (RandomCrop in their Datasets.py)
TRAINING_CROP_PX = 256
_MAT_HEADER = b"MATLAB 5.0 MAT-file, Platform: posix, Created by: simscatter"


#: a sample's .mat before compression [bytes per pixel]: float32 images, CleanWater, enhanced_images
#: (4 channels each), P (5), Diffuse, Specular1, Specular2 (3 each), AoLP, AoLP_rad, DoLP, IrawD,
#: IrawS, depth (1 each) = 32 x 4 bytes, I_Normal_gt (3 x uint8) and mask (1); compression gains
#: little on noisy floats (a full-size sample, 1224x1024 px: 165 MB before, about 100 MB after)
MAT_BYTES_PER_PX = 32 * 4 + 3 + 1


#: what else one sample may write, at most [bytes per pixel]: its Pol folder's six PNGs (four 8-bit
#: analyzer images, the mask, 3-channel normals; level-1 deflate grows incompressible data < 1%) and
#: its object-view's Raw folder, which each sample rewrites (mask, normals PNG, float32 normal EXR)
FILES_BYTES_PER_PX = 8 + 1 + 3 + 3 * 4
#: with options [bytes per pixel]: the raw mosaic (2 x 2 sensor pixels per image pixel, 16-bit at
#: most), ``--exr`` (nine float32 channels), ``--truth`` (seven float32 maps and a bool mask),
#: ``--separate`` (two more float32 images of 4 channels in the .mat)
MOSAIC_BYTES_PER_PX, EXR_BYTES_PER_PX, TRUTH_BYTES_PER_PX, SEPARATE_BYTES_PER_PX = 4 * 2, 9 * 4, 7 * 4 + 1, 2 * 4 * 4
#: a sample's sidecar and its files' headers, at most [bytes]
SAMPLE_OVERHEAD_BYTES = 1 << 20


def sample_bytes_bound(width_px: int, height_px: int, *, mosaic: bool = False, exr: bool = False,
                       truth: bool = False, separate: bool = False) -> int:
    """Bytes one sample of ``width_px`` x ``height_px`` images writes at most: its .mat before
    compression and every other file it lands (a full-size sample: 197 MB; the default rig's
    samples write about 106 MB)."""
    per_px = (MAT_BYTES_PER_PX + FILES_BYTES_PER_PX + MOSAIC_BYTES_PER_PX * mosaic + EXR_BYTES_PER_PX * exr
              + TRUTH_BYTES_PER_PX * truth + SEPARATE_BYTES_PER_PX * separate)
    return per_px * width_px * height_px + SAMPLE_OVERHEAD_BYTES


def size_line(n_samples: int, width_px: int, height_px: int, spp: int) -> str:
    """What a run will write, said before it: samples, size and the .mat bytes (an upper bound)."""
    per = MAT_BYTES_PER_PX * width_px * height_px / 1e6
    return (f"{n_samples} samples at {width_px}x{height_px} px, {spp} spp: up to {per:.3g} MB per sample's .mat "
            f"({MAT_BYTES_PER_PX} bytes per pixel before compression), {n_samples * per:.3g} MB in all")


#: zlib level of the PNGs: an 8-bit full-size analyzer image in 0.03 s at level 1 (564 kB) against
#: 0.17 s at PIL's default 6 (485 kB); six PNGs per sample
PNG_ZLIB_LEVEL = 1


def _png(path: Path, array: np.ndarray) -> None:
    Image.fromarray(array).save(path, format="PNG", optimize=False, compress_level=PNG_ZLIB_LEVEL)


def to_u8(x: np.ndarray) -> np.ndarray:
    return np.round(np.clip(x, 0.0, 1.0) * 255.0).astype(np.uint8)


#: deflate level of the .mat's compressed variables, by ISA-L (Intel's Intelligent Storage
#: Acceleration Library, through python-isal; levels 0-3), whose zlib streams any inflater reads.
#: On a full-size sample (1224x1024, 165.4 MB before compression; BENCHMARKS.md "The full twin,
#: measured") ISA-L level 2 gives 101.1 MB in 0.41 s of CPU, zlib level 1 100.7 MB in 3.08 s and
#: scipy's zlib level 6 98.8 MB in 8.9 s: noisy float32 mantissas hardly compress, so the fastest
#: deflate that keeps the size wins
MAT_DEFLATE_LEVEL = 2
#: MATLAB v5 data type of a compressed element (MAT-File Format, MathWorks, 2023, Table 1-1)
_MI_COMPRESSED = 15


def mat_bytes(cap) -> bytes:
    """The sample's .mat: :func:`simscatter.products.mat_arrays` as MATLAB v5 with a fixed header text."""
    return mat_v5_bytes(mat_arrays(cap))


def mat_v5_bytes(arrays: dict, level: int = MAT_DEFLATE_LEVEL, threads: int = 2,
                 zlib_level: int | None = None) -> bytes:
    """``arrays`` as a MATLAB v5 file whose every variable is one compressed element (miCOMPRESSED,
    a zlib stream), as ``scipy.io.savemat(do_compression=True)`` writes them, deflated by ISA-L at
    ``level`` or, given ``zlib_level``, by zlib at that level (at 6 the bytes are scipy's), the
    elements compressed on ``threads`` threads (both release the GIL). The header's descriptive
    text is fixed (no timestamp). ISA-L's bytes are the same run after run on one machine; another
    CPU may choose other kernels and other (equally valid) bytes."""
    import struct
    import zlib
    from concurrent.futures import ThreadPoolExecutor

    from isal import isal_zlib

    def element(name):  # one variable's miMATRIX element, uncompressed: savemat's bytes after the header
        buf = io.BytesIO()
        scipy.io.savemat(buf, {name: arrays[name]}, do_compression=False, format="5")
        return buf.getbuffer()[128:]

    if zlib_level is None:
        def deflate(name):
            return isal_zlib.compress(element(name), level)
    else:
        def deflate(name):
            return zlib.compress(element(name), zlib_level)
    names = list(arrays)
    with ThreadPoolExecutor(max(1, threads)) as pool:
        packed = list(pool.map(deflate, names))
    header = io.BytesIO()
    scipy.io.savemat(header, {}, format="5")
    head = bytearray(header.getvalue()[:128])
    head[:116] = _MAT_HEADER.ljust(116, b" ")  # replace the timestamped descriptive text
    return bytes(head) + b"".join(struct.pack("<II", _MI_COMPRESSED, len(z)) + z for z in packed)


def _jsonable(x):
    """+-inf (ideal polarizers' extinction ratio) as the strings "inf"/"-inf"; NaN stays an error."""
    if isinstance(x, float) and np.isinf(x):
        return "inf" if x > 0 else "-inf"
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def sidecar_bytes(cap) -> bytes:
    return (json.dumps(_jsonable(cap.metadata), indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def raw_image(cap) -> tuple[str, Image.Image]:
    """The raw mosaic as the dataset's Raw folder has it: 8-bit BMP, or 12-bit values in a 16-bit PNG."""
    if cap.metadata.get("sensor", {}).get("mosaic") == "png12":
        dn = np.round(np.clip(cap.raw, 0.0, 1.0) * 4095.0).astype(np.uint16)
        return ".png", Image.fromarray(dn)
    return ".bmp", Image.fromarray(to_u8(cap.raw))


def _replace_dir(src: Path, dst: Path) -> None:
    if dst.exists():
        trash = dst.with_name(f".old-{dst.name}-{os.getpid()}")
        os.replace(dst, trash)
        os.replace(src, dst)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(src, dst)


def _stage(out: Path, cap, exr: bool, stage: Path) -> list[tuple[Path, Path]]:
    """Write every file of one sample into ``stage``; returns the (staged, final) moves, the .mat last."""
    if exr and cap.stokes is None:
        raise ValueError(f"{cap.name}: no Stokes render kept with this capture; cannot write its EXR")
    gt = cap.ground_truth
    pol = stage / cap.name
    pol.mkdir()
    for k, angle in enumerate(polar.ANGLES_DEG):
        _png(pol / f"{angle}.png", to_u8(cap.images[..., k]))
    _png(pol / "mask.png", gt.mask.astype(np.uint8) * 255)
    _png(pol / "Normal_gt.png", normal_to_u8(gt.normal_cam, gt.mask))
    (stage / f"{cap.name}.json").write_bytes(sidecar_bytes(cap))
    (stage / f"{cap.name}.mat").write_bytes(mat_bytes(cap))
    raw_stage = stage / "raw"  # MuS-Polar3D_Raw/<Object>_<view>/
    raw_stage.mkdir()
    shutil.copyfile(pol / "mask.png", raw_stage / "mask.png")
    shutil.copyfile(pol / "Normal_gt.png", raw_stage / "Normal_gt.png")
    _exr.write_exr(raw_stage / "normal.exr", _exr.normal_channels(gt.normal_cam, gt.mask),
                   "normals, camera frame (x right, y up, z towards the camera): R, G, B = x, y, z; 0 off the mask")
    if cap.raw is not None:
        ext, img = raw_image(cap)
        img.save(raw_stage / f"{cap.name}{ext}", **({"format": "PNG", "compress_level": PNG_ZLIB_LEVEL} if ext == ".png"
                                                   else {"format": "BMP"}))
    folder = out / RAW_DIR / cap.name.rsplit("_", 1)[0]
    moves = [(f, folder / f.name) for f in sorted(raw_stage.iterdir())]
    if exr:
        _exr.write_exr(stage / f"{cap.name}.exr",
                       _exr.stokes_channels(cap.stokes, gt.depth_m, gt.normal_cam, gt.mask),
                       "S0-S3: Stokes radiance before the sensor model (x = image right, y = image up); "
                       "Z: camera-frame depth [m]; N.X/N.Y/N.Z: camera-frame normals; mask: 1 on the object")
        moves.append((stage / f"{cap.name}.exr", out / EXR_DIR / f"{cap.name}.exr"))
    return moves + [(pol, out / POL_DIR / cap.name), (stage / f"{cap.name}.json", out / MAT_DIR / f"{cap.name}.json"),
                    (stage / f"{cap.name}.mat", out / MAT_DIR / f"{cap.name}.mat")]


def write_sample(out_dir: str | Path, cap, exr: bool = False) -> list[Path]:
    """Write one sample in the dataset layout (with ``exr``, also its Stokes EXR); returns the final paths."""
    return write_samples(out_dir, [cap], exr)


def write_samples(out_dir: str | Path, caps, exr: bool = False) -> list[Path]:
    """Write samples all or none (``render``: the clean reference and its turbid sample): every file
    of every sample is staged first, then each sample is moved into place, its .mat last. A failure
    while staging (a full disk) leaves none of them. Returns the final paths."""
    out = Path(out_dir)
    (out / POL_DIR).mkdir(parents=True, exist_ok=True)
    (out / MAT_DIR).mkdir(parents=True, exist_ok=True)
    try:
        with contextlib.ExitStack() as stages:
            plans = [_stage(out, cap, exr, stages.enter_context(staging_dir(out, cap.name))) for cap in caps]
            written = []
            for moves in plans:  # renames only from here: no space needed
                for src, dst in moves:
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    _replace_dir(src, dst) if src.is_dir() else os.replace(src, dst)
                    written.append(dst)
            return written
    except OSError as exc:  # a full disk's write() error names no file: name the samples and the folder
        if exc.filename:
            raise
        names = ", ".join(c.name for c in caps)
        raise OSError(exc.errno, f"{exc.strerror or exc} (writing sample {names})", str(out)) from exc
