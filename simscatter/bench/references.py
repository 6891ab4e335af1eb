"""Rendering the converged reference windows of :mod:`simscatter.reference` (``python -m simscatter.bench
--quality-reference --record``) and the crops of them the quality benchmark compares.

A window is rendered as a crop of the frame (``render.crop_px``: Mitsuba's film crop, the frame's
own pixels); clean water on its own, the turbid doses in one dose-series pass. A reference is two
independent halves, so that its own noise is known.
"""
from __future__ import annotations

import io
import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from ..reference import DOSES_ML, SCENE, WINDOW_H_PX, WINDOW_W_PX, Window, data_path
from . import code_commit


def spec_of(win: Window):
    """The window's scene: the default rig with the window's object, unbiased, camera noise off."""
    from .._paths import data_dir
    from ..config import load_scene
    return load_scene(data_dir("scenes") / f"{SCENE}.toml").with_overrides(win.overrides)


def render_window(win: Window, spp: int, seed: int, doses_ml=DOSES_ML, extra_overrides: dict | None = None,
                  x_px: int | None = None, y_px: int | None = None, w_px: int = WINDOW_W_PX,
                  h_px: int = WINDOW_H_PX) -> tuple[np.ndarray, float]:
    """(doses, h, w, 4) S0..S3 of a crop at ``spp`` with ``seed`` and the CPU seconds it took: clean
    water on its own, the turbid doses in one pass. The crop is the window unless (x, y, w, h) [px
    of the rendered frame] say otherwise; ``extra_overrides``: scene keys on top (the preview's size)."""
    from ..materials import load_material
    from ..simulate import Shot, backend
    backend()
    x = win.x_px if x_px is None else x_px
    y = win.y_px if y_px is None else y_px
    spec = spec_of(win).with_overrides(dict(extra_overrides or {}, **{"render.crop_px": [x, y, w_px, h_px]}))
    material = load_material(spec.object.material)
    out = [None] * len(doses_ml)
    c0 = time.process_time()
    turbid = [d for d in doses_ml if d > 0]
    if any(d <= 0 for d in doses_ml):
        shot = Shot(spec, material, "front", 0.0)
        scene = shot.scene(spp=spp)
        img = shot.render(scene, seed, shot.sample_count(scene))
        del scene
        out[list(doses_ml).index(0.0)] = img
    if turbid:
        shot = Shot(spec, material, "front", turbid[0])
        if len(turbid) > 1:
            scene = shot.series_scene(turbid, spp=spp)
            imgs = Shot.render_series(scene, seed, shot.sample_count(scene))
        else:
            scene = shot.scene(spp=spp)
            imgs = shot.render(scene, seed, shot.sample_count(scene))[None]
        del scene
        for d, img in zip(turbid, imgs):
            out[list(doses_ml).index(d)] = img
    return np.stack(out), time.process_time() - c0


def window_mask(win: Window) -> np.ndarray:
    """(h, w) bool: the window's object pixels (traced ground truth of the frame's rays)."""
    from ..materials import load_material
    from ..simulate import Shot
    spec = spec_of(win).with_overrides({"render.crop_px": [win.x_px, win.y_px, WINDOW_W_PX, WINDOW_H_PX]})
    shot = Shot(spec, load_material(spec.object.material), "front", 0.0)
    return shot.trace(shot.scene(albedo=False, spp=1)).mask


def render_reference(win: Window, spp_per_half: int, seeds=(1001, 1002), out: Path | None = None,
                     log=print) -> Path:
    """Render window ``win`` as two halves of ``spp_per_half`` each and write its npz (atomically)."""
    from .._atomic import atomic_path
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
            "code_commit": code_commit(), "date": time.strftime("%Y-%m-%d"),
            "command": f"python -m simscatter.bench --quality-reference --record --windows {win.name} "
                       f"--reference-spp {spp_per_half}",
            "content": "a, b: (dose, row, column, S0..S3) float32 radiance before the sensor model, two independent "
                       "halves; mask: the window's object pixels (traced ground truth)"}
    buf = io.BytesIO()
    np.savez_compressed(buf, a=halves[0], b=halves[1], mask=mask, meta=np.array(json.dumps(meta)))
    path = out or data_path(win.name)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    return path
