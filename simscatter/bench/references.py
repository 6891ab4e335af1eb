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

from ..reference import DOSE_SPP_PER_HALF, DOSES_ML, SCENE, WINDOW_H_PX, WINDOW_W_PX, Window, data_path
from . import code_commit


def spec_of(win: Window):
    """The window's scene: the default rig with the window's object, unbiased, camera noise off."""
    from .._paths import data_dir
    from ..config import load_scene
    return load_scene(data_dir("scenes") / f"{SCENE}.toml").with_overrides(win.overrides)


def render_window(win: Window, spp: int, seed: int, doses_ml=DOSES_ML, extra_overrides: dict | None = None,
                  x_px: int | None = None, y_px: int | None = None, w_px: int = WINDOW_W_PX,
                  h_px: int = WINDOW_H_PX, mixture: str | None = None) -> tuple[np.ndarray, float]:
    """(doses, h, w, 4) S0..S3 of a crop at ``spp`` with ``seed`` and the CPU seconds it took: clean
    water on its own, the turbid doses in one pass (``mixture``: its hero-dose mixture, None: the
    scene's). The crop is the window unless (x, y, w, h) [px of the rendered frame] say otherwise;
    ``extra_overrides``: scene keys on top (the preview's size)."""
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
            scene = shot.series_scene(turbid, spp=spp, mixture=mixture)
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


#: a dose renders in pieces of at most this many spp per half; each piece is kept in the pieces
#: folder until its window is written, so that a killed run resumes where it stopped
PIECE_SPP = 10000


def piece_seed(dose_ml: float, half: int, k: int) -> int:
    """The render seed of piece ``k`` of half ``half`` (0, 1) of a dose: distinct per dose, half and
    piece, and from the test renders' seeds (:data:`simscatter.bench.quality.TEST_SEEDS`)."""
    return 10_000 + 1_000 * int(round(dose_ml)) + 100 * half + k


def _piece(win: Window, dose_ml: float, half: int, k: int, spp: int, pieces: Path, log) -> tuple[np.ndarray, float]:
    """One piece ((h, w, 4) S0..S3, CPU s): read from ``pieces`` if it was rendered, else rendered and kept."""
    from .._atomic import atomic_path
    path = pieces / f"{win.name}_{dose_ml:g}ml_half{half}_piece{k}_{spp}spp.npz"
    if path.is_file():
        with np.load(path) as z:
            return z["img"], float(z["cpu_s"])
    img, cpu = render_window(win, spp, piece_seed(dose_ml, half, k), doses_ml=(dose_ml,))
    if not np.all(np.isfinite(img)):
        raise RuntimeError(f"{win.name}: {dose_ml:g} ml, half {half}, piece {k} has NaN or Inf pixels")
    buf = io.BytesIO()
    np.savez(buf, img=img[0], cpu_s=cpu)
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    log(f"{win.name}: {dose_ml:g} ml, half {half}, piece {k} ({spp} spp, seed {piece_seed(dose_ml, half, k)}) "
        f"rendered in {cpu:.0f} CPU s")
    return img[0], cpu


def _existing(path: Path, win: Window) -> dict:
    """{dose: (a, b, entry)} of the window's file at ``path``, each dose's entry from its
    ``meta["doses"]``; empty if there is no such file (or it is of another window)."""
    if not path.is_file():
        return {}
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        if meta["window"] != asdict(win):
            return {}
        return {float(e["dose_ml"]): (z["a"][i], z["b"][i], e) for i, e in enumerate(meta["doses"])}


def render_reference(win: Window, plan: dict = DOSE_SPP_PER_HALF, out: Path | None = None,
                     pieces: Path | None = None, log=print) -> Path:
    """Write window ``win``'s npz (atomically) with every dose of ``plan`` ({dose [ml]: spp per half}),
    each rendered on its own as two halves of independent pieces (:data:`PIECE_SPP`). A dose the
    file at ``out`` already holds at ``plan``'s depth or deeper is kept as it is; the pieces of a
    killed run are read from ``pieces`` (default: a folder next to ``out``) and removed once the
    window is written."""
    from .._atomic import atomic_path
    path = out or data_path(win.name)
    pieces = pieces or path.with_name(path.stem + ".pieces")
    have = _existing(path, win)
    doses = sorted(plan)
    a, b, entries = [], [], []
    for d in doses:
        if d in have and have[d][2]["spp_per_half"] >= plan[d]:
            ha, hb, e = have[d]
            log(f"{win.name}: {d:g} ml kept ({e['spp_per_half']} spp per half, {e['rendered']})")
        else:
            n = -(-plan[d] // PIECE_SPP)
            if plan[d] % n:
                raise ValueError(f"{d:g} ml: {plan[d]} spp per half do not split into {n} equal pieces")
            pieces.mkdir(parents=True, exist_ok=True)
            halves, cpu = [], 0.0
            for h in (0, 1):
                imgs = []
                for k in range(n):
                    img, c = _piece(win, d, h, k, plan[d] // n, pieces, log)
                    imgs.append(img)
                    cpu += c
                halves.append(np.mean(imgs, axis=0))
            ha, hb = halves
            e = {"dose_ml": d, "spp_per_half": int(plan[d]),
                 "seeds": [[piece_seed(d, h, k) for k in range(n)] for h in (0, 1)],
                 "rendered": "alone" + (f", {n} pieces of {plan[d] // n} spp per half, averaged" if n > 1 else ""),
                 "cpu_s": cpu, "code_commit": code_commit(), "date": time.strftime("%Y-%m-%d")}
        a.append(np.asarray(ha, np.float32))
        b.append(np.asarray(hb, np.float32))
        entries.append(e)
    a, b = np.stack(a), np.stack(b)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise RuntimeError(f"{win.name}: the reference has NaN or Inf pixels")
    mask = window_mask(win)
    meta = {"window": asdict(win), "doses_ml": doses, "doses": entries, "scene": SCENE, "overrides": win.overrides,
            "size_px": [WINDOW_W_PX, WINDOW_H_PX], "frame_px": [1224, 1024], "view": "front",
            "code_commit": code_commit(), "date": time.strftime("%Y-%m-%d"),
            "command": f"python -m simscatter.bench --quality-reference --record --windows {win.name}",
            "content": "a, b: (dose, row, column, S0..S3) float32 radiance before the sensor model, two independent "
                       "halves; mask: the window's object pixels (traced ground truth); doses: how each dose was "
                       "rendered (spp per half, the seeds of each half's pieces, CPU s of both halves)"}
    buf = io.BytesIO()
    np.savez_compressed(buf, a=a, b=b, mask=mask, meta=np.array(json.dumps(meta)))
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(buf.getvalue())
    if pieces.is_dir():
        for p in pieces.glob(f"{win.name}_*.npz"):
            p.unlink()
        if not any(pieces.iterdir()):
            pieces.rmdir()
    return path
