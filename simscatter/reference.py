"""Converged reference windows: full-pixel-pitch crops of the default rig, each rendered as two
independent halves so that its own noise is known (:mod:`simscatter.quality` uses them).

A window is a ``WINDOW_W_PX`` x ``WINDOW_H_PX`` crop of the 1224 x 1024 frame (front view) straddling
an object's silhouette, so that object and backdrop are both in it; its offsets and size are
multiples of ``PREVIEW_BLOCK`` so that a render at 1/4 of the size sees whole blocks of it. It is
rendered with Mitsuba's film crop: the crop's pixels are the full frame's pixels (the box filter
and the camera are unchanged). Turbid doses come from one dose-series pass, clean water (0 ml) from
its own render (docs/dose-series.md). Stored: S0..S3 before the sensor model, per dose and half,
the object mask of the window (traced ground truth), and how it was made.

``python -m simscatter.bench --quality-reference`` renders them (15-17 CPU minutes per window at the
shipped 2 x 10,000 spp); ``render/data/reference_<window>.npz`` ship with the package.
"""
from __future__ import annotations

import io
import json
import subprocess
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path

import numpy as np

WINDOW_W_PX, WINDOW_H_PX = 64, 56
#: a preview render's pixel is this many full pixels on a side (box filter: their mean)
PREVIEW_BLOCK = 4
#: the doses of every reference [ml]: clean water and two turbid levels of the dataset's 0-60 ml
DOSES_ML = (0.0, 30.0, 60.0)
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


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def crop_extra(shot, spp: int, x_px: int, y_px: int, w_px: int, h_px: int) -> dict:
    """The scene's ``sensor`` entry at ``spp`` with its film cropped to (x, y, w, h) pixels of its frame."""
    from .medium import coefficients
    from .render.scene import scene_dict
    sensor = scene_dict(shot.render_spec, shot.material, coefficients(shot.spec, 0.0), spp=spp)["sensor"]
    film = dict(sensor["film"], crop_offset_x=int(x_px), crop_offset_y=int(y_px),
                crop_width=int(w_px), crop_height=int(h_px))
    return {"sensor": dict(sensor, film=film)}


def spec_of(win: Window):
    from ._paths import data_dir
    from .config import load_scene
    return load_scene(data_dir("scenes") / f"{SCENE}.toml").with_overrides(win.overrides)


def render_window(win: Window, spp: int, seed: int, doses_ml=DOSES_ML, extra_overrides: dict | None = None,
                  x_px: int | None = None, y_px: int | None = None, w_px: int = WINDOW_W_PX,
                  h_px: int = WINDOW_H_PX) -> tuple[np.ndarray, float]:
    """(doses, h, w, 4) S0..S3 of a crop at ``spp`` with ``seed`` and the CPU seconds it took: clean
    water on its own, the turbid doses in one pass. The crop is the window unless (x, y, w, h) [px
    of the rendered frame] say otherwise; ``extra_overrides``: scene keys on top (the preview's size)."""
    from .materials import load_material
    from .simulate import Shot, backend
    backend()
    spec = spec_of(win).with_overrides(extra_overrides or {})
    material = load_material(spec.object.material)
    x = win.x_px if x_px is None else x_px
    y = win.y_px if y_px is None else y_px
    out = [None] * len(doses_ml)
    c0 = time.process_time()
    turbid = [d for d in doses_ml if d > 0]
    if any(d <= 0 for d in doses_ml):
        shot = Shot(spec, material, "front", 0.0)
        scene = shot.scene(spp=spp, extra=crop_extra(shot, spp, x, y, w_px, h_px))
        img = shot.render(scene, seed, shot.sample_count(scene))
        del scene
        out[list(doses_ml).index(0.0)] = img
    if turbid:
        shot = Shot(spec, material, "front", turbid[0])
        extra = crop_extra(shot, spp, x, y, w_px, h_px)
        if len(turbid) > 1:
            scene = shot.series_scene(turbid, spp=spp, extra=extra)
            imgs = Shot.render_series(scene, seed, shot.sample_count(scene))
        else:
            scene = shot.scene(spp=spp, extra=extra)
            imgs = shot.render(scene, seed, shot.sample_count(scene))[None]
        del scene
        for d, img in zip(turbid, imgs):
            out[list(doses_ml).index(d)] = img
    return np.stack(out), time.process_time() - c0


def window_mask(win: Window) -> np.ndarray:
    """(h, w) bool: the window's object pixels (traced ground truth at the full frame)."""
    from .materials import load_material
    from .simulate import Shot
    spec = spec_of(win)
    shot = Shot(spec, load_material(spec.object.material), "front", 0.0)
    mask = shot.trace(shot.scene(albedo=False, spp=1)).mask
    return mask[win.y_px: win.y_px + WINDOW_H_PX, win.x_px: win.x_px + WINDOW_W_PX]


def render_reference(win: Window, spp_per_half: int, seeds=(1001, 1002), out: Path | None = None,
                     log=print) -> Path:
    """Render window ``win`` as two halves of ``spp_per_half`` each and write its npz (atomically)."""
    from ._atomic import atomic_path
    halves, cpu = [], []
    for s in seeds:
        img, c = render_window(win, spp_per_half, s)
        halves.append(img.astype(np.float32))
        cpu.append(c)
        log(f"{win.name}: half with seed {s} rendered in {c:.0f} CPU s")
    if not all(np.all(np.isfinite(h)) for h in halves):
        raise RuntimeError(f"{win.name}: the reference has NaN or Inf pixels")
    mask = window_mask(win)
    meta = {"window": asdict(win), "doses_ml": list(DOSES_ML), "spp_per_half": int(spp_per_half),
            "seeds": list(seeds), "cpu_s_per_half": cpu, "scene": SCENE, "overrides": win.overrides,
            "size_px": [WINDOW_W_PX, WINDOW_H_PX], "frame_px": [1224, 1024], "view": "front",
            "code_commit": _commit(), "date": time.strftime("%Y-%m-%d"),
            "command": f"python -m simscatter.bench --quality-reference --windows {win.name} --reference-spp {spp_per_half}",
            "content": "a, b: (dose, row, column, S0..S3) float32 radiance before the sensor model, two independent "
                       "halves; mask: the window's object pixels (traced ground truth)"}
    buf = io.BytesIO()
    np.savez_compressed(buf, a=halves[0], b=halves[1], mask=mask, meta=np.array(json.dumps(meta)))
    path = out or data_path(win.name)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    return path
