"""Training samples from a dataset in the MuS-Polar3D layout, the networks' input features and the
training crops (numpy and scipy only: no torch here).

A dataset folder holds ``MuS-Polar3D_Mat/<Object>_<view>_<k>.mat`` (``scipy.io.loadmat``; keys in
docs/output-formats.md). Only turbid samples (k >= 1) are used. Which samples: ``names`` (an explicit
list, ``Name`` or ``Name.mat``), else the dataset's split list ``<split>_list_withoutcleanwater.csv``
(what ``simscatter sweep`` and ``pretrain`` write) or ``<split>_list.csv`` (the Mamba-SfP spelling;
header ``name``, rows ``<name>.mat``), else, in a folder with no split list at all (``simscatter
render``'s), every k >= 1 sample, as ``simscatter export`` does.

Tasks (:data:`FEATURES`, :data:`TARGETS`):

- ``descatter``: input the four turbid images I0, I45, I90, I135 (``images``, in [0, 1]), target
  ``CleanWater``'s four images.
- ``normals``: input the four images, the DoP and the AoP as cos 2 AoP, sin 2 AoP (``simscatter.polar``;
  the double angle makes the 180-deg-periodic AoP continuous), target the unit normals decoded from
  ``I_Normal_gt`` (u8 / 255 x 2 - 1, renormalised) on the ``mask``.

Inputs are used as stored, without normalisation (images and DoP in [0, 1], cos/sin in [-1, 1]).

Training crops (:func:`crop_window`): a ``crop`` x ``crop`` window whose mask share is more than a half
(the MuS-Polar3D paper, Sec. IV; the authors' loaders redraw until ``mask.sum() / crop^2 > 0.5``).
"""
from __future__ import annotations

import csv
import io
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.io

from .. import polar
from ..config import SpecError
from ..writers.mus_polar3d import MAT_DIR

#: the split-list names looked for at the dataset's top, in this order
SPLIT_FILES = ("{}_list_withoutcleanwater.csv", "{}_list.csv")
SPLITS = ("train", "val", "test", "all")
NAME = re.compile(r"^(?P<object>[^_]+)_(?P<view>[^_]+)_(?P<k>\d+)$")

FEATURES = {
    "descatter": ("I0", "I45", "I90", "I135"),
    "normals": ("I0", "I45", "I90", "I135", "DoP", "cos2AoP", "sin2AoP"),
}
TARGETS = {
    "descatter": "CleanWater (H, W, 4) I0, I45, I90, I135 in [0, 1]",
    "normals": "unit normals from I_Normal_gt (u8 / 255 x 2 - 1, renormalised), camera frame x right, y up, "
               "z towards the camera, on the mask",
}
OUT_CHANNELS = {"descatter": 4, "normals": 3}
NORMALISATION = "none: the images and DoP as stored in [0, 1], cos 2 AoP and sin 2 AoP in [-1, 1]"
#: the .mat keys each task reads (the mask: the crop rule, and the normals' loss)
KEYS = {"descatter": ("images", "CleanWater", "mask"), "normals": ("images", "I_Normal_gt", "mask")}
#: the smallest training crop [px]: the SSIM window is 11 px
MIN_CROP_PX = 16
CROP_RULE = ("a crop x crop window drawn uniformly among those whose mask share is > 1/2 (the MuS-Polar3D "
             "paper, Sec. IV; the same distribution as the authors' redraw loop), else the window with the "
             "largest share; samples smaller than the crop shrink the crop of the whole run to the smallest side")


def features(images: np.ndarray, task: str) -> np.ndarray:
    """(H, W, 4) I0, I45, I90, I135 -> (C, H, W) float32, the task's input channels (:data:`FEATURES`)."""
    img = np.asarray(images, np.float32)
    if img.ndim != 3 or img.shape[2] != 4:
        raise ValueError(f"images must be (H, W, 4) I0, I45, I90, I135, got {img.shape}")
    chans = [img[..., i] for i in range(4)]
    if task == "normals":
        s = polar.stokes_from_images(img.astype(np.float64))
        phi = polar.aolp(s)
        chans += [polar.dolp(s), np.cos(2.0 * phi), np.sin(2.0 * phi)]
    elif task != "descatter":
        raise ValueError(f"unknown task {task!r}")
    return np.ascontiguousarray(np.stack(chans, axis=0), dtype=np.float32)


def decode_normals(normal_u8: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """I_Normal_gt (H, W, 3) uint8 -> (H, W, 3) float32 unit normals on ``mask``, 0 elsewhere."""
    n = np.asarray(normal_u8, np.float64) / 255.0 * 2.0 - 1.0
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    m = np.asarray(mask, bool) & (norm[..., 0] > 1e-6)
    return np.where(m[..., None], n / np.maximum(norm, 1e-6), 0.0).astype(np.float32)


@dataclass
class Sample:
    """One sample's arrays, channels first: ``x`` (C, H, W) the input features, ``y`` (C', H, W) the
    target, ``mask`` (H, W) bool, and the summed-area table of the mask for the crop rule."""
    name: str
    x: np.ndarray
    y: np.ndarray
    mask: np.ndarray
    sat: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.x.nbytes + self.y.nbytes + self.mask.nbytes + self.sat.nbytes


def _read_list(path: Path) -> list[str]:
    try:
        rows = list(csv.reader(io.StringIO(path.read_text())))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise SpecError(f"{path}: not a readable split list ({exc})") from None
    if not rows or [c.strip() for c in rows[0]] != ["name"]:
        raise SpecError(f"{path}: a split list needs the header 'name'")
    return [r[0].strip() for r in rows[1:] if r and r[0].strip()]


def _stem(name: str) -> str:
    return name[:-4] if name.endswith(".mat") else name


def sample_names(dataset_dir: str | Path, split: str = "train", names=None) -> list[str]:
    """The turbid samples (k >= 1) to use, sorted as given: ``names``, else the split list (module
    docstring). Refuses a missing folder, an empty list, a name that is not a turbid sample of the
    dataset, with SpecError."""
    ds = Path(dataset_dir)
    mats = ds / MAT_DIR
    if not ds.is_dir():
        raise SpecError(f"--dataset {ds}: no such folder")
    if not mats.is_dir():
        raise SpecError(f"--dataset {ds}: no {MAT_DIR}/ folder (expected the MuS-Polar3D layout)")
    if names is not None:
        chosen = [_stem(str(n).strip()) for n in names if str(n).strip()]
        if not chosen:
            raise SpecError(f"--dataset {ds}: the list of sample names is empty")
        source = "the names given"
    else:
        if split not in SPLITS:
            raise SpecError(f"split {split!r} must be one of {', '.join(SPLITS)}")
        lists = [ds / f.format(split) for f in SPLIT_FILES]
        present = [p for p in lists if p.is_file()]
        any_list = any((ds / f.format(s)).is_file() for f in SPLIT_FILES for s in SPLITS)
        if present:
            chosen = [_stem(n) for n in _read_list(present[0])]
            source = present[0].name
            chosen = [n for n in chosen if not (NAME.match(n) and int(NAME.match(n)["k"]) == 0)]
        elif any_list:
            raise SpecError(f"--dataset {ds}: no {split} split list ({' or '.join(p.name for p in lists)})")
        else:  # a folder from `render`: every turbid sample
            chosen = sorted(p.stem for p in mats.glob("*.mat") if NAME.match(p.stem) and int(NAME.match(p.stem)["k"]) >= 1)
            source = f"every k >= 1 sample in {MAT_DIR}/ (no split lists)"
        if not chosen:
            raise SpecError(f"--dataset {ds}: the {split} split is empty ({source})")
    if len(set(chosen)) != len(chosen):
        dup = sorted({n for n in chosen if chosen.count(n) > 1})
        raise SpecError(f"--dataset {ds}: sample(s) listed twice: {', '.join(dup[:5])}")
    for n in chosen:
        m = NAME.match(n)
        if not m:
            raise SpecError(f"--dataset {ds}: {n!r} is not a sample name <Object>_<view>_<k>")
        if int(m["k"]) < 1:
            raise SpecError(f"--dataset {ds}: {n} is clean water (k = 0); training uses turbid samples (k >= 1)")
        if not (mats / f"{n}.mat").is_file():
            raise SpecError(f"--dataset {ds}: {source} names {n}, which is not in {MAT_DIR}/")
    return chosen


def _check_keys(path: Path, task: str) -> tuple[int, int]:
    """The sample's (H, W) from the .mat's variable table, refusing missing keys or shapes."""
    try:
        table = {n: tuple(s) for n, s, _ in scipy.io.whosmat(path)}
    except Exception as exc:  # noqa: BLE001 - an unreadable file is bad input
        raise SpecError(f"{path}: not a readable .mat file ({type(exc).__name__}: {exc})") from None
    need = KEYS[task]
    missing = [k for k in need if k not in table]
    if missing:
        what = "descattering needs the clean-water reference" if task == "descatter" else \
            "normal training needs the ground-truth normals and the mask"
        raise SpecError(f"{path}: no {', '.join(repr(k) for k in missing)} key ({what})")
    hw = table["images"][:2]
    if len(table["images"]) != 3 or table["images"][2] != 4:
        raise SpecError(f"{path}: 'images' is {table['images']}, expected (H, W, 4)")
    want = {"CleanWater": hw + (4,), "I_Normal_gt": hw + (3,), "mask": hw}
    for k in need[1:]:
        if table[k] != want[k]:
            raise SpecError(f"{path}: '{k}' is {table[k]}, expected {want[k]} to match 'images'")
    return int(hw[0]), int(hw[1])


def _sat(mask: np.ndarray) -> np.ndarray:
    """Summed-area table with a zero first row and column: sum of mask[r0:r1, c0:c1] =
    S[r1, c1] - S[r0, c1] - S[r1, c0] + S[r0, c0]."""
    s = np.zeros((mask.shape[0] + 1, mask.shape[1] + 1), np.int64)
    s[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0, dtype=np.int64), axis=1)
    return s


def window_counts(sat: np.ndarray, crop: int) -> np.ndarray:
    """Mask pixels in every crop x crop window: (H - crop + 1, W - crop + 1), [r, c] = window at (r, c)."""
    return sat[crop:, crop:] - sat[:-crop, crop:] - sat[crop:, :-crop] + sat[:-crop, :-crop]


def crop_window(sat: np.ndarray, crop: int, rng: np.random.Generator) -> tuple[int, int]:
    """Top-left (row, col) of a training window (the MuS-Polar3D crop rule).

    The authors' loaders draw a uniform window and draw again until more than half of it is on the
    mask (``mask.sum() / crop^2 > 0.5``), without a bound. Conditioned on acceptance that is a uniform
    choice among the qualifying windows, which this makes directly (every window's count from the
    summed-area table ``sat``): the same distribution, and no loop that can run forever. When no
    window qualifies (the object covers less than half of any window), it takes one of the windows
    with the most mask pixels, uniformly."""
    counts = window_counts(sat, crop)
    ok = np.flatnonzero(2 * counts.ravel() > crop * crop)
    if ok.size == 0:
        ok = np.flatnonzero(counts.ravel() == counts.max())
    i = int(ok[rng.integers(ok.size)])
    return divmod(i, counts.shape[1])


class SampleSet:
    """The samples of one dataset for one task, read on first use and kept in memory up to
    ``cache_mb`` (then read again when drawn: a full-size sample is ~45 MB in memory)."""

    def __init__(self, dataset_dir: str | Path, task: str, *, split: str = "train", names=None,
                 cache_mb: float = 4096.0):
        if task not in FEATURES:
            raise SpecError(f"--task {task!r} must be one of {', '.join(FEATURES)}")
        self.dataset_dir, self.task = Path(dataset_dir), task
        self.names = sample_names(dataset_dir, split, names)
        self.paths = [self.dataset_dir / MAT_DIR / f"{n}.mat" for n in self.names]
        self.shapes = [_check_keys(p, task) for p in self.paths]
        self.cache_bytes = cache_mb * 2 ** 20
        self._cache: dict[int, Sample] = {}

    def __len__(self) -> int:
        return len(self.names)

    @property
    def min_side(self) -> int:
        return min(min(s) for s in self.shapes)

    def load(self, i: int) -> Sample:
        if i in self._cache:
            return self._cache[i]
        s = read_sample(self.paths[i], self.task)
        if sum(c.nbytes for c in self._cache.values()) + s.nbytes <= self.cache_bytes:
            self._cache[i] = s
        return s

    def batch(self, indices, crop: int, rng: np.random.Generator):
        """(x (B, C, crop, crop), y (B, C', crop, crop), mask (B, crop, crop)) float32/bool: one window
        per sample, drawn with ``rng`` in the order given."""
        xs, ys, ms = [], [], []
        for i in indices:
            s = self.load(int(i))
            r, c = crop_window(s.sat, crop, rng)
            xs.append(s.x[:, r:r + crop, c:c + crop])
            ys.append(s.y[:, r:r + crop, c:c + crop])
            ms.append(s.mask[r:r + crop, c:c + crop])
        return np.stack(xs), np.stack(ys), np.stack(ms)


def read_sample(path: Path, task: str) -> Sample:
    """One .mat as a :class:`Sample` for ``task``; SpecError naming the file when it cannot be used."""
    try:
        mat = scipy.io.loadmat(path, variable_names=list(KEYS[task]))
    except Exception as exc:  # noqa: BLE001
        raise SpecError(f"{path}: not a readable .mat file ({type(exc).__name__}: {exc})") from None
    for k in KEYS[task]:
        if k not in mat:
            raise SpecError(f"{path}: no {k!r} key")
    images = np.asarray(mat["images"], np.float32)
    mask = np.asarray(mat["mask"]).astype(bool)
    if images.ndim != 3 or images.shape[2] != 4 or mask.shape != images.shape[:2]:
        raise SpecError(f"{path}: 'images' {images.shape} / 'mask' {mask.shape} are not (H, W, 4) / (H, W)")
    if task == "descatter":
        target = np.asarray(mat["CleanWater"], np.float32)
        if target.shape != images.shape:
            raise SpecError(f"{path}: 'CleanWater' {target.shape} does not match 'images' {images.shape}")
        y = np.ascontiguousarray(np.moveaxis(target, -1, 0))
    else:
        normal = np.asarray(mat["I_Normal_gt"])
        if normal.shape != images.shape[:2] + (3,):
            raise SpecError(f"{path}: 'I_Normal_gt' {normal.shape} does not match 'images' {images.shape[:2]}")
        y = np.ascontiguousarray(np.moveaxis(decode_normals(normal, mask), -1, 0))
    x = features(images, task)
    for key, arr in (("images", x), ("target", y)):
        if not np.isfinite(arr).all():
            raise SpecError(f"{path}: non-finite values (NaN/Inf) in the {key}")
    return Sample(path.stem, x, y, mask, _sat(mask))


def effective_crop(crop: int, min_side: int) -> int:
    """The run's crop [px]: ``crop``, or the smallest sample side where a sample is smaller."""
    c = min(int(crop), int(min_side))
    if c < MIN_CROP_PX:
        raise SpecError(f"the samples' smallest side is {min_side} px: training needs >= {MIN_CROP_PX} px "
                        "(render larger images)")
    return c


def steps_per_epoch(n_samples: int, batch: int) -> int:
    return math.ceil(n_samples / batch)
