"""Converged reference windows: full-pixel-pitch crops of the default rig, each rendered as two
independent halves so that its own noise is known (:mod:`simscatter.quality` uses them).

A window is a ``WINDOW_W_PX`` x ``WINDOW_H_PX`` crop of the 1224 x 1024 frame (front view) straddling
an object's silhouette, so that object and backdrop are both in it; its offsets and size are
multiples of ``PREVIEW_BLOCK`` so that a render at 1/4 of the size sees whole blocks of it. It is
rendered with Mitsuba's film crop: the crop's pixels are the full frame's pixels (the box filter
and the camera are unchanged). Turbid doses come from one dose-series pass, clean water (0 ml) from
its own render (docs/dose-series.md). Stored: S0..S3 before the sensor model, per dose and half,
the object mask of the window (traced ground truth), and how it was made.

``python -m simscatter.bench --quality-reference --record`` renders them (:mod:`simscatter.bench.references`;
the doses of :data:`DOSE_SPP_PER_HALF`, about 50-60 CPU minutes per window); ``render/data/reference_<window>.npz``
ship with the package, each dose's depth and seeds in its ``meta["doses"]``.
"""
from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

WINDOW_W_PX, WINDOW_H_PX = 64, 56
#: a preview render's pixel is this many full pixels on a side (box filter: their mean)
PREVIEW_BLOCK = 4
#: the doses of every reference [ml]: clean water, the ends and the middle of the dataset's 10-60 ml
DOSES_ML = (0.0, 10.0, 30.0, 60.0)
#: each dose's samples per half: at 60 ml the camera's noise is lowest against the render's, and
#: 10,000 spp left the reference's own noise (its floor) at 0.95-1.15x the camera's; 40,000 take it
#: to <= 0.5x (BENCHMARKS.md "Quality")
DOSE_SPP_PER_HALF = {0.0: 10000, 10.0: 20000, 30.0: 10000, 60.0: 40000}
#: the base scene of every window (overrides below); camera noise off, full frame
SCENE = "mus_polar3d"
FILE = "reference_{}.npz"


@dataclass(frozen=True)
class Window:
    """One reference crop: object shape, material, texture and where it sits in the full frame."""
    name: str
    shape: str
    material: str
    texture: str
    x_px: int          # left column in the 1224 x 1024 frame
    y_px: int          # top row
    what: str          # what the window holds

    @property
    def overrides(self) -> dict:
        return {"object.shape": self.shape, "object.material": self.material, "object.texture": self.texture,
                "camera.noise": "off", "render.quality": "reference", "render.width_px": 0, "render.height_px": 0}


WINDOWS = (
    Window("vase_resin", "vase", "resin", "none", 872, 484, "the default object's right silhouette at mid height"),
    Window("vase_rich", "vase", "resin", "rich", 316, 608, "the vase with a rich albedo texture, its left silhouette"),
    Window("sphere_glazed", "sphere", "glazed_ceramic", "none", 580, 188,
           "a glazed ceramic sphere's top: the ceiling panel's highlight and the silhouette"),
)


def window(name: str) -> Window:
    for w in WINDOWS:
        if w.name == name:
            return w
    raise ValueError(f"unknown reference window '{name}' (windows: {', '.join(w.name for w in WINDOWS)})")


@dataclass
class Reference:
    """A loaded reference: halves ``a``, ``b`` (doses, h, w, 4) S0..S3, ``mask`` (h, w) object pixels,
    ``backdrop`` (h, w) backdrop pixels (None: every pixel outside the mask)."""
    window: Window
    doses_ml: tuple
    a: np.ndarray
    b: np.ndarray
    mask: np.ndarray
    meta: dict
    backdrop: np.ndarray | None = None

    def regions(self) -> tuple[np.ndarray, np.ndarray]:
        """(object, backdrop) boolean masks of the window."""
        return self.mask, (~self.mask if self.backdrop is None else self.backdrop)

    def dose_index(self, dose_ml: float) -> int:
        for i, d in enumerate(self.doses_ml):
            if abs(d - dose_ml) < 1e-9:
                return i
        raise ValueError(f"the reference '{self.window.name}' holds {list(self.doses_ml)} ml, not {dose_ml:g}")

    def blocks(self, n: int = PREVIEW_BLOCK) -> "Reference":
        """The same reference seen by a render whose pixels are n x n of these (box filter: the
        means of n x n blocks). A block that holds both object and backdrop is in neither region."""
        h, w = self.a.shape[1] // n, self.a.shape[2] // n

        def down(x):
            return x[:, :h * n, :w * n].reshape(x.shape[0], h, n, w, n, *x.shape[3:]).mean(axis=(2, 4))
        m = self.mask[:h * n, :w * n].reshape(h, n, w, n).mean(axis=(1, 3))
        return Reference(self.window, self.doses_ml, down(self.a), down(self.b), m == 1.0, dict(self.meta, block=n),
                         backdrop=m == 0.0)


def data_path(name: str) -> Path:
    return Path(str(resources.files("simscatter.render"))) / "data" / FILE.format(name)


def load(name: str) -> Reference:
    """The shipped reference of window ``name``; a clear error when it was never rendered."""
    w = window(name)
    p = data_path(name)
    if not p.is_file():
        raise FileNotFoundError(f"no reference for window '{name}' at {p}: render it with "
                                "python -m simscatter.bench --quality-reference")
    with np.load(p) as z:
        meta = json.loads(str(z["meta"]))
        return Reference(w, tuple(meta["doses_ml"]), z["a"].astype(np.float64), z["b"].astype(np.float64),
                         z["mask"].astype(bool), meta)


def available() -> list[str]:
    return [w.name for w in WINDOWS if data_path(w.name).is_file()]
