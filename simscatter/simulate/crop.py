"""Full-pitch crops: a window of the frame, placed around the object.

A crop (``render.crop_px``) renders only a window of the full frame with the frame's camera, tank,
lights and medium: Mitsuba's film crop keeps the frame's pixel grid and box filter, so each of the
crop's pixels is the frame's pixel in expectation, and its ground truth is traced with the frame's
own rays (:meth:`simscatter.simulate.Shot.trace`). The exposure gain is the frame's (fixed, or with
``camera.exposure = "auto"`` set from the whole frame's clean render: ``capture``).

:func:`place_window` chooses where the window of an object-view sits, from a seed:

1. the object mask at every ``STRIDE_PX``-th pixel centre of the frame (a coarse trace through the
   walls, 1/16 of the frame's rays);
2. every offset whose window holds more than ``MIN_OBJECT_FRACTION`` object pixels by that
   estimate, shuffled by the seed;
3. the first of them whose exact mask (the window's own pixel centres, as the capture traces them)
   holds more than that fraction; at most ``MAX_TRIES`` exact traces.

So every placed window holds more than half object pixels by its traced mask: the authors'
loaders keep a 256 x 256 window when ``mask.sum() / 65536 > 0.5`` (``RandomCrop`` in MuS-Polar3D's
``Datasets.py``), so a crop of that size is always kept at once; a larger crop is placed only where
at least one of its 256 x 256 sub-windows holds more than half, so that their loop ends. When no window of that size can hold more than half object
pixels, placement fails (:class:`simscatter.config.SpecError`) and says the best fraction.
"""
from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import numpy as np

from ..config import SpecError
from ..writers.mus_polar3d import TRAINING_CROP_PX

STRIDE_PX = 4
MIN_OBJECT_FRACTION = 0.5
MAX_TRIES = 16
#: a fixed word in the placement's seed sequence (ASCII "crop")
_CROP_WORD = 0x63726F70
RULE = (f"offset drawn uniformly (numpy default_rng(SeedSequence([seed, sha256(key)[0:4], sha256(key)[4:8], "
        f"0x{_CROP_WORD:08x}])).permutation) among the offsets whose window holds > {MIN_OBJECT_FRACTION} object "
        f"pixels by the mask traced at every {STRIDE_PX}th pixel centre; the first whose exact traced mask "
        f"holds > {MIN_OBJECT_FRACTION} is taken")


@dataclass(frozen=True)
class Window:
    """A placed crop: (x, y, width, height) [px of the frame, x right, y down from the top-left]."""
    x_px: int
    y_px: int
    width_px: int
    height_px: int
    object_fraction: float     # of the window's pixels, by its exactly traced mask
    candidates: int            # offsets that passed the coarse estimate
    tries: int                 # exact traces it took
    seed: int                  # the placement's seed
    key: str                   # the object-view it was drawn for (<Object>_<view>)

    @property
    def crop_px(self) -> list[int]:
        return [self.x_px, self.y_px, self.width_px, self.height_px]

    def to_dict(self) -> dict:
        return dict(asdict(self), rule=RULE)


def window_rng(seed: int, key: str) -> np.random.Generator:
    """The generator that places the crop of object-view ``key`` rendered with ``seed``."""
    d = hashlib.sha256(key.encode("utf-8")).digest()
    words = [int(seed), int.from_bytes(d[0:4], "little"), int.from_bytes(d[4:8], "little"), _CROP_WORD]
    return np.random.default_rng(np.random.SeedSequence(words))


def check_size(spec, size_px) -> tuple[int, int]:
    """(width, height) of a crop checked against the spec's frame: bad input otherwise."""
    w, h = (int(v) for v in size_px)
    if w < 1 or h < 1:
        raise SpecError(f"crop {w}x{h} px: width and height must be >= 1")
    if w > spec.width_px or h > spec.height_px:
        raise SpecError(f"crop {w}x{h} px is larger than the {spec.width_px}x{spec.height_px} px frame")
    return w, h


def window_fractions(coarse: np.ndarray, width_px: int, height_px: int, stride: int = STRIDE_PX) -> np.ndarray:
    """Estimated object fraction of the window at every offset (y, x) of the frame, from the mask
    sampled at pixel centres ``stride * j + stride // 2`` (rows and columns of ``coarse``)."""
    ch, cw = coarse.shape
    frame_h, frame_w = ch * stride, cw * stride
    ii = np.zeros((ch + 1, cw + 1))
    ii[1:, 1:] = np.cumsum(np.cumsum(coarse.astype(np.float64), axis=0), axis=1)
    off = stride // 2

    def span(n_frame, size, n_coarse):
        """First and one-past-last coarse index inside [o, o + size) for every offset o."""
        o = np.arange(n_frame - size + 1)
        lo = np.clip(-(-(o - off) // stride), 0, n_coarse)
        hi = np.clip((o + size - 1 - off) // stride + 1, 0, n_coarse)
        return lo, hi
    ylo, yhi = span(frame_h, height_px, ch)
    xlo, xhi = span(frame_w, width_px, cw)
    total = (ii[yhi][:, xhi] - ii[ylo][:, xhi] - ii[yhi][:, xlo] + ii[ylo][:, xlo])
    count = np.multiply.outer(yhi - ylo, xhi - xlo)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def _trainable(mask: np.ndarray, n: int = TRAINING_CROP_PX) -> bool:
    """Whether the authors' training loop finds a window in this crop: some n x n sub-window holds
    more than MIN_OBJECT_FRACTION object pixels (always true for a crop of n x n itself; a crop smaller
    than n in a direction cannot be trained on by their loaders whatever it holds)."""
    h, w = mask.shape
    if h < n or w < n:
        return True
    ii = np.zeros((h + 1, w + 1))
    ii[1:, 1:] = np.cumsum(np.cumsum(mask, axis=0), axis=1)
    sums = ii[n:, n:] - ii[:-n, n:] - ii[n:, :-n] + ii[:-n, :-n]
    return bool((sums > MIN_OBJECT_FRACTION * n * n).any())


def place_window(shot, size_px, seed: int, key: str) -> Window:
    """The crop of ``shot``'s frame (``shot.spec`` without a crop of its own) of ``size_px`` (width,
    height), placed by ``seed`` so that more than half of its pixels see the object."""
    spec = shot.spec
    if spec.crop is not None:
        raise ValueError("place_window takes the shot of the whole frame")
    w, h = check_size(spec, size_px)
    W, H = spec.width_px, spec.height_px
    if W % STRIDE_PX or H % STRIDE_PX:   # a frame off the stride: the coarse grid covers what it can
        W, H = W - W % STRIDE_PX, H - H % STRIDE_PX
    cy, cx = np.mgrid[0:H // STRIDE_PX, 0:W // STRIDE_PX]
    px = (cx * STRIDE_PX + STRIDE_PX // 2 + 0.5).ravel()
    py = (cy * STRIDE_PX + STRIDE_PX // 2 + 0.5).ravel()
    coarse = shot.object_mask_at(px, py).reshape(cy.shape)
    est = window_fractions(coarse, w, h)
    # offsets up to the frame's own edge (the coarse grid may stop short of it by < STRIDE_PX)
    ny, nx = spec.height_px - h + 1, spec.width_px - w + 1
    full = np.zeros((ny, nx))
    full[:est.shape[0], :est.shape[1]] = est[:ny, :nx]
    ok = np.flatnonzero(full.ravel() > MIN_OBJECT_FRACTION)
    best = float(full.max()) if full.size else 0.0
    order = ok[window_rng(seed, key).permutation(len(ok))] if len(ok) else ok
    tries = 0
    for flat in order[:MAX_TRIES]:
        y, x = divmod(int(flat), nx)
        tries += 1
        iy, ix = np.mgrid[y:y + h, x:x + w]
        mask = shot.object_mask_at((ix + 0.5).ravel(), (iy + 0.5).ravel()).reshape(h, w)
        frac = float(mask.mean())
        if frac > MIN_OBJECT_FRACTION and _trainable(mask):
            return Window(x, y, w, h, frac, int(len(ok)), tries, int(seed), key)
        best = max(best, frac)
    raise SpecError(f"{key}: no {w}x{h} px window of the {spec.width_px}x{spec.height_px} px frame holds more than "
                    f"{MIN_OBJECT_FRACTION:.0%} object pixels (at most {best:.1%} by the traced mask, "
                    f"{tries} windows tried): use a smaller crop or a larger object")
