"""Loading a weights file and predicting whole frames.

``load_weights(path, task=None) -> Predictor`` reads the file written by :func:`simscatter.learn.train.train`
with ``torch.load(..., weights_only=True)`` (tensors, dicts, lists, numbers and strings only: no code
runs on loading) and refuses, as one-line SpecErrors naming the file, a missing file, a file that is
not a torch file, is truncated or fails the archive's CRC-32 checks (torch.load does not check them),
a torch file that is not a simscatter weights file, weights whose tensors do not fit the stored
architecture, and (with ``task``) weights of the other task.

``Predictor.predict(images, mask=None)``: (H, W, 4) I0, I45, I90, I135 in [0, 1] ->

- ``descatter``: (H, W, 4) float32, clipped to [0, 1];
- ``normals``: (H, W, 3) float32 unit normals in the camera frame of ``I_Normal_gt`` (x right, y up,
  z towards the camera), 0 off ``mask`` when one is given.

A frame no larger than the training crop goes through the network at once; a larger one in
overlapping windows of the training crop's size (stride 3/4 of it; as the MuS-Polar3D authors
evaluate, sliding 256 x 256 windows over the frame), blended with a Hann weight. GroupNorm normalises
each input by its own statistics, so a whole frame, mostly backdrop, is not what the network learned
on: on four held-out objects at 10-60 ml (the learning benchmark's weights) whole frames gave
34.8 deg mean normal error and 21.06 dB against 20.8 deg and 22.35 dB in windows (docs/experiments.md).
In ``torch.inference_mode``.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from . import TASKS, WEIGHTS_FORMAT, WEIGHTS_VERSION, require_torch
from ..config import SpecError


class WrongTask(SpecError):
    """A weights file of the other task (descattering weights where normals are asked, or back)."""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0][:200]}" if text else type(exc).__name__


def load_archive(p: Path, what: str = "weights file"):
    """``torch.load(p, weights_only=True)`` of an intact torch archive, else SpecError naming ``what``
    and the file: missing, not a zip archive (truncated, another format), a record failing its CRC-32
    (torch.load does not check them: damaged tensor bytes would load as weights), unreadable."""
    torch = require_torch()
    if not p.is_file():
        raise SpecError(f"{what} {p}: no such file")
    if not zipfile.is_zipfile(p):
        raise SpecError(f"{what} {p}: not a PyTorch file (truncated, corrupt or another format)")
    try:
        with zipfile.ZipFile(p) as z:
            damaged = z.testzip()
    except Exception as exc:  # noqa: BLE001
        raise SpecError(f"{what} {p}: corrupt ({_one_line(exc)})") from None
    if damaged is not None:
        raise SpecError(f"{what} {p}: corrupt (its record {damaged} fails its CRC-32 check)")
    try:
        return torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - a damaged archive raises many types
        raise SpecError(f"{what} {p}: cannot be read ({_one_line(exc)})") from None


def read_weights_file(path: str | Path) -> dict:
    """The weights file's dict, validated as a simscatter weights file (module docstring)."""
    p = Path(path)
    d = load_archive(p)
    if not isinstance(d, dict) or d.get("format") != WEIGHTS_FORMAT:
        raise SpecError(f"weights file {p}: a PyTorch file but not simscatter weights (no format "
                        f"{WEIGHTS_FORMAT!r}; write them with python -m simscatter.learn train)")
    if d.get("version") != WEIGHTS_VERSION:
        raise SpecError(f"weights file {p}: format version {d.get('version')!r}, this simscatter reads {WEIGHTS_VERSION}")
    for key in ("task", "arch", "state_dict", "features"):
        if key not in d:
            raise SpecError(f"weights file {p}: no {key!r} entry")
    if d["task"] not in TASKS:
        raise SpecError(f"weights file {p}: unknown task {d['task']!r}")
    return d


class Predictor:
    """A loaded network: :meth:`predict` for arrays, :meth:`method` for ``simscatter evaluate``."""

    def __init__(self, path: Path, info: dict, model):
        self.path, self.info, self.model = path, info, model
        self.task = info["task"]
        self.features = tuple(info["features"])

    @property
    def window_px(self) -> int:
        """The side of the windows a larger frame is predicted in: the training crop's."""
        t = self.info.get("training", {})
        return int(t.get("crop_used_px") or t.get("crop_px") or 256)

    def predict(self, images: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """(H, W, 4) -> (H, W, 4) descattered images or (H, W, 3) unit normals (module docstring)."""
        from .data import features
        img = np.asarray(images, np.float32)
        if img.ndim != 3 or img.shape[2] != 4:
            raise ValueError(f"images must be (H, W, 4) I0, I45, I90, I135, got {img.shape}")
        if not np.isfinite(img).all():
            raise ValueError("images contain non-finite values (NaN/Inf)")
        x = features(img, self.task)
        n = self.window_px
        h, w = img.shape[:2]
        if h <= n and w <= n:
            y = self._network(x)
        else:   # overlapping windows, Hann-weighted (positive everywhere: every pixel is covered)
            n_h, n_w = min(n, h), min(n, w)
            hann = np.outer(np.hanning(n_h + 2)[1:-1], np.hanning(n_w + 2)[1:-1]).astype(np.float64)
            y = np.zeros((x.shape[0] if self.task == "descatter" else 3, h, w))
            weight = np.zeros((h, w))
            for r in _starts(h, n_h):
                for c in _starts(w, n_w):
                    y[:, r:r + n_h, c:c + n_w] += hann * self._network(x[:, r:r + n_h, c:c + n_w])
                    weight[r:r + n_h, c:c + n_w] += hann
            y /= weight
        if self.task == "normals":
            norm = np.linalg.norm(y, axis=0, keepdims=True)
            facing = np.array([0.0, 0.0, 1.0]).reshape(3, 1, 1)   # a zero vector faces the camera
            y = np.where(norm > 1e-8, y / np.maximum(norm, 1e-8), facing)
        else:
            y = np.clip(y, 0.0, 1.0)
        out = np.ascontiguousarray(np.moveaxis(y, 0, -1)).astype(np.float32)
        if self.task == "normals" and mask is not None:
            m = np.asarray(mask, bool)
            if m.shape != img.shape[:2]:
                raise ValueError(f"mask {m.shape} does not match the images {img.shape[:2]}")
            out = np.where(m[..., None], out, np.float32(0.0))
        if not np.isfinite(out).all():
            raise RuntimeError("the network produced non-finite values")
        return out

    def _network(self, x: np.ndarray) -> np.ndarray:
        """The network's raw output (C, h, w) float64 for input features (C_in, h, w)."""
        torch = require_torch()
        with torch.inference_mode():
            return self.model(torch.from_numpy(np.ascontiguousarray(x))[None])[0].double().numpy()

    def method(self, images, meta=None) -> np.ndarray:
        """The signature of simscatter's descattering methods and normal predictors
        (``simscatter/descatter/methods.py``): normal predictors get ``meta["mask"]``."""
        mask = None if meta is None else meta.get("mask")
        return self.predict(images, mask if self.task == "normals" else None)


def _starts(size: int, n: int) -> list[int]:
    """Window offsets along a side of ``size`` px: stride 3/4 of ``n``, the last one flush with the end."""
    out = list(range(0, size - n + 1, max(1, (3 * n) // 4)))
    if out[-1] != size - n:
        out.append(size - n)
    return out


def load_weights(path: str | Path, task: str | None = None) -> Predictor:
    """A :class:`Predictor` from a weights file; ``task`` (descatter, normals) refuses the other task's."""
    torch = require_torch()
    from .model import build
    p = Path(path)
    d = read_weights_file(p)
    if task is not None and d["task"] != task:
        raise WrongTask(f"weights file {p}: trained for {d['task']}, not {task}")
    try:
        model = build(d["arch"])
        model.load_state_dict(d["state_dict"], strict=True)
    except SpecError as exc:
        raise SpecError(f"weights file {p}: bad architecture ({exc})") from None
    except Exception as exc:  # noqa: BLE001 - missing or misshapen tensors
        raise SpecError(f"weights file {p}: the tensors do not fit the stored architecture ({_one_line(exc)})") from None
    model.eval()
    for t in model.state_dict().values():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise SpecError(f"weights file {p}: non-finite (NaN/Inf) weights")
    return Predictor(p, d, model)
