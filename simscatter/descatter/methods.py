"""Descattering methods: the built-ins, and loading a user's method by name.

A method takes the four angle images ``images`` (H, W, 4) float32 I0, I45, I90, I135 in [0, 1] and,
optionally, the sample's metadata ``meta`` (a dict: ``name``, ``dose_ml``, ``dose_index``, ``mask``
(H, W) bool, ``sidecar`` (the sample's JSON sidecar or None), ``truth`` (the simulator's truth maps
or None)), and returns four descattered images (H, W, 4).

Built-ins (``BUILTINS``):

- ``identity``: the raw data.
- ``dcp``: Dark Channel Prior, He, Sun & Tang, CVPR 2009 / TPAMI 33(12) 2011 ("He et al. 2010").
  The four angle images are the channels: the dark channel is the minimum over the four and over a
  ``patch_px`` square; the veiling light A (per angle) is the brightest input among the 0.1 % of
  pixels with the brightest dark channel; t = 1 - omega min(I / A), refined with a guided filter
  (He, Sun & Tang, ECCV 2010, in place of soft matting) on the mean intensity; J = (I - A) / max(t, t0) + A.
- ``retinex``: multi-scale Retinex, Jobson, Rahman & Woodell, IEEE TIP 6(7) 1997: R = sum_i w_i
  [log I - log(G_sigma_i * I)] on the mean intensity S0/2, scales (15, 80, 250) px at the dataset's
  1224 px width (scaled with the image width), equal weights; R is stretched to [0, 1] between its
  1st and 99th percentiles, and each angle image is multiplied by the same gain R / (S0/2), so DoP
  and AoP are kept.
- ``schechner_karpel``: polarization descattering, Schechner & Karpel, IEEE J. Oceanic Eng. 30(3)
  2005: B_inf and the backscatter's DoP p_scat and AoP from object-free pixels
  (:func:`schechner_karpel_estimate`), then B = (I_par - I_perp) / p_scat, t = 1 - B / B_inf,
  J = (I - B) / t (:func:`schechner_karpel`).
- ``oracle``: the simulator's truth, J = (I - B) / t_object inside the mask (:func:`oracle_restore`; the maps: ``simscatter/writers/truth.py``): the true
  backscatter B removed and the true transmission of the object's light undone, forward scattering
  included (with the direct transmission t alone, I - B > J t in this forward-scattering emulsion and
  the object comes out 1.2-1.5x too bright). It cannot undo the dimmer light reaching the object.

A trained network: ``learned:PATH``, a weights file of ``python -m simscatter.learn train``
(docs/learning.md), loaded when named (a bad file is refused then, before any sample) and run in
this process (kind ``learned``): descattering weights as a method, normal weights as a predictor.

A user's method: ``package.module:function`` (imported; the function takes ``images`` or
``(images, meta)``), or a shell command holding ``{input}`` and ``{output}`` (and optionally
``{meta}``): ``{input}`` is an .npy of the images (H, W, 4) float32, ``{meta}`` a JSON file of the
sidecar plus name and dose, and the command must write an .npy (H, W, 4) to ``{output}``.
"""
from __future__ import annotations

import importlib
import inspect
import json
import os
import pickle
import re
import select
import shlex
import signal
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import ndimage

from .. import polar
from ..config import SpecError
from ..writers.truth import TruthMaps

# --------------------------------------------------------------------------- Schechner & Karpel


@dataclass(frozen=True)
class SKEstimate:
    """Backscatter far from the camera (B_inf), from object-free pixels."""
    b_inf_stokes: np.ndarray  # (3,) S0, S1, S2 of B_inf (image units)
    b_inf_images: np.ndarray  # (4,) B_inf seen through the 0/45/90/135 polarizers
    p_scat: float             # DoP of the backscatter, (B_max - B_min) / (B_max + B_min)
    aop_scat_rad: float       # its AoP in [0, pi), counter-clockwise from image right

    @property
    def b_inf(self) -> float:
        return float(self.b_inf_stokes[0])


def schechner_karpel_estimate(images: np.ndarray, background_mask: np.ndarray) -> SKEstimate:
    """B_inf (per angle and as Stokes), p_scat and the backscatter's AoP from object-free pixels.

    ``images`` (H, W, 4) I0, I45, I90, I135; ``background_mask`` (H, W) bool, True where no object is
    seen (there the signal is taken to be fully attenuated, t = 0, so I = B_inf). The Stokes vector
    of B_inf is the mean over those pixels; p_scat and the AoP are its DoP and AoP."""
    bg = np.asarray(background_mask, bool)
    if bg.shape != images.shape[:2]:
        raise ValueError(f"background mask {bg.shape} does not match the images {images.shape[:2]}")
    if not bg.any():
        raise ValueError("no object-free pixels to estimate B_inf from")
    s = polar.stokes_from_images(np.asarray(images, np.float64)[bg]).mean(axis=0)
    lin = float(np.hypot(s[1], s[2]))
    p = float(np.clip(lin / s[0], 0.0, 1.0)) if s[0] > 0 else 0.0
    return SKEstimate(b_inf_stokes=s, b_inf_images=polar.four_angles(s), p_scat=p,
                      aop_scat_rad=float(np.mod(0.5 * np.arctan2(s[2], s[1]), np.pi)))


def schechner_karpel(images: np.ndarray, background_mask: np.ndarray | None = None, *,
                     estimate: SKEstimate | None = None, t_min: float = 0.05, p_min: float = 0.01,
                     smooth_px: float = 0.0, return_maps: bool = False):
    """Schechner-Karpel descattering of the four angle images (H, W, 4).

    With the backscatter polarized at AoP a with DoP p_scat (the object's own light taken as
    unpolarized), the polarization difference along a, I_par - I_perp = S1 cos 2a + S2 sin 2a,
    comes from the backscatter alone: B = (I_par - I_perp) / p_scat (total intensity S0 units),
    t = 1 - B / B_inf, and per angle J_t = (I_t - B_t) / t with B_t = B/2 (1 + p_scat cos 2(t - a)).
    t is clipped to [t_min, 1] and B to [0, S0]; p_scat below ``p_min`` is refused (the backscatter
    carries no usable polarization). ``smooth_px`` > 0: the polarization difference is first smoothed
    with a Gaussian of that sigma [px] (B varies slowly; dividing by p_scat ~ 0.2 multiplies the
    pixel noise by ~5). Returns J (H, W, 4), or (J, t, B_images) with ``return_maps``."""
    imgs = np.asarray(images, np.float64)
    est = estimate or schechner_karpel_estimate(imgs, background_mask)
    if est.p_scat < p_min:
        raise ValueError(f"backscatter DoP p_scat = {est.p_scat:.4f} < {p_min}: nothing to descatter with")
    if est.b_inf <= 0:
        raise ValueError("B_inf <= 0")
    s = polar.stokes_from_images(imgs)
    a = est.aop_scat_rad
    diff = s[..., 1] * np.cos(2 * a) + s[..., 2] * np.sin(2 * a)
    if smooth_px > 0:
        diff = ndimage.gaussian_filter(diff, smooth_px, mode="nearest")
    b = np.clip(diff / est.p_scat, 0.0, s[..., 0])
    t = np.clip(1.0 - b / est.b_inf, t_min, 1.0)
    ang = np.radians(polar.ANGLES_DEG)
    b_t = 0.5 * b[..., None] * (1.0 + est.p_scat * np.cos(2.0 * (ang - a)))
    j = (imgs - b_t) / t[..., None]
    return (j, t, b_t) if return_maps else j


def _schechner_karpel_method(images, meta):
    mask = np.asarray(meta["mask"], bool)
    # object-free pixels: off the mask and at least 3 px from it (its blurred, forward-scattered rim)
    bg = ~ndimage.binary_dilation(mask, iterations=3)
    # B smoothed over ~1 % of the image width (1.6 px at 160 px, 12 px at the dataset's 1224)
    return schechner_karpel(images, bg if bg.any() else ~mask, smooth_px=SK_SMOOTH_FRACTION * images.shape[1])


SK_SMOOTH_FRACTION = 0.01


# --------------------------------------------------------------------------- DCP


def _box(x: np.ndarray, r: int) -> np.ndarray:
    return ndimage.uniform_filter(x, size=2 * r + 1, mode="reflect")


def guided_filter(guide: np.ndarray, src: np.ndarray, radius_px: int, eps: float) -> np.ndarray:
    """He, Sun & Tang, ECCV 2010: the edge-preserving local linear filter of ``src`` by ``guide``."""
    mi, ms = _box(guide, radius_px), _box(src, radius_px)
    cov = _box(guide * src, radius_px) - mi * ms
    var = _box(guide * guide, radius_px) - mi * mi
    a = cov / (var + eps)
    b = ms - a * mi
    return _box(a, radius_px) * guide + _box(b, radius_px)


def dark_channel_prior(images: np.ndarray, patch_px: int = 15, omega: float = 0.95, t0: float = 0.1,
                       top_fraction: float = 0.001, guided_radius_px: int = 30, guided_eps: float = 1e-3,
                       return_maps: bool = False):
    """He et al.'s dark channel prior with the four angle images as the channels (module docstring)."""
    imgs = np.asarray(images, np.float64)
    h, w, _ = imgs.shape
    patch = max(1, min(patch_px, h, w))
    dark = ndimage.minimum_filter(imgs.min(axis=-1), size=patch, mode="nearest")
    n = max(1, int(round(top_fraction * h * w)))
    idx = np.argsort(dark.ravel(), kind="stable")[-n:]
    cand = imgs.reshape(-1, 4)[idx]
    a = cand[np.argmax(cand.sum(axis=1))]  # the brightest input pixel among them
    a = np.maximum(a, 1e-6)
    t = 1.0 - omega * ndimage.minimum_filter((imgs / a).min(axis=-1), size=patch, mode="nearest")
    r = max(1, min(guided_radius_px, (min(h, w) - 1) // 2))
    t = guided_filter(imgs.mean(axis=-1), t, r, guided_eps)
    t = np.maximum(t, t0)
    j = (imgs - a) / t[..., None] + a
    return (j, t, a) if return_maps else j


# --------------------------------------------------------------------------- Retinex

RETINEX_SIGMAS_PX = (15.0, 80.0, 250.0)
DATASET_WIDTH_PX = 1224


def multiscale_retinex(images: np.ndarray, sigmas_px=RETINEX_SIGMAS_PX, reference_width_px: int = DATASET_WIDTH_PX,
                       low_pct: float = 1.0, high_pct: float = 99.0, eps: float = 1e-4) -> np.ndarray:
    """Jobson et al.'s MSR on the mean intensity, applied to the four images as one gain (docstring)."""
    imgs = np.asarray(images, np.float64)
    lum = imgs.mean(axis=-1)
    log_i = np.log(lum + eps)
    scale = imgs.shape[1] / reference_width_px
    r = np.zeros_like(lum)
    for s in sigmas_px:
        r += log_i - np.log(ndimage.gaussian_filter(lum, max(s * scale, 0.5), mode="reflect") + eps)
    r /= len(sigmas_px)
    lo, hi = np.percentile(r, [low_pct, high_pct])
    out = np.clip((r - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.full_like(r, 0.5)
    gain = out / (lum + eps)
    return imgs * gain[..., None]


# --------------------------------------------------------------------------- oracle


def oracle(images: np.ndarray, meta: dict) -> np.ndarray:
    """J = (I - B) / t_object inside the mask from the simulator's truth maps, I - B off it, clipped
    to [0, 1] (:func:`oracle_restore`)."""
    tr = meta.get("truth")
    if tr is None:
        raise MethodSkipped("no truth file for this sample (MuS-Polar3D_Truth/<name>.npz; "
                            "simscatter evaluate --make-truth computes them from the sidecars)")
    return oracle_restore(images, tr, meta["mask"])


def oracle_restore(images: np.ndarray, maps: TruthMaps, mask: np.ndarray, t_min: float = 1e-3) -> np.ndarray:
    """(I - B) / t_object inside ``mask``, or (I - B) t_clean / t where the truth has no ``t_object``
    (the direct transmission only: it over-brightens behind forward scattering); off the object
    I - B: the true backscatter removed, the black backdrop's own transmission (not rendered) left
    at 1. Clipped to [0, 1]."""
    imgs = np.asarray(images, np.float64)
    m = np.asarray(mask, bool) & maps.mask
    if maps.t_object is not None:
        gain = 1.0 / np.maximum(maps.t_object.astype(np.float64), t_min)
    else:
        gain = maps.t_clean / np.maximum(maps.t.astype(np.float64), t_min)
    j = (imgs - maps.B) * np.where(m, gain, 1.0)[..., None]
    return np.clip(j, 0.0, 1.0)


class MethodSkipped(Exception):
    """The method cannot run on this sample for a stated, expected reason (reported, not a failure)."""


BUILTINS: dict[str, Callable] = {
    "identity": lambda images, meta: np.array(images, np.float64),
    "dcp": lambda images, meta: dark_channel_prior(images),
    "retinex": lambda images, meta: multiscale_retinex(images),
    "schechner_karpel": _schechner_karpel_method,
    "oracle": oracle,
}
LABELS = {"identity": "Raw data", "dcp": "DCP", "retinex": "Retinex", "schechner_karpel": "Schechner-Karpel",
          "oracle": "Oracle"}

# --------------------------------------------------------------------------- loading


@dataclass(frozen=True)
class Method:
    name: str                   # as given on the command line
    kind: str                   # builtin, learned, python, shell
    fn: Callable                # fn(images, meta) -> array

    @property
    def label(self) -> str:
        return LABELS.get(self.name, self.name).replace("|", "/")


_PY = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_][\w.]*$")


def _wrap_python(target: Callable) -> Callable:
    try:
        n = len([p for p in inspect.signature(target).parameters.values()
                 if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)])
    except (TypeError, ValueError):
        n = 2
    return (lambda images, meta: target(images, meta)) if n >= 2 else (lambda images, meta: target(images))


def _jsonable_meta(meta: dict) -> dict:
    return {"name": meta.get("name"), "dose_ml": meta.get("dose_ml"), "dose_index": meta.get("dose_index"),
            "sidecar": meta.get("sidecar")}


#: default seconds a user's method may take on one sample (``simscatter evaluate --timeout``)
TIMEOUT_S = 600.0


class MethodFailed(RuntimeError):
    """A method run in its own process failed; the message already names the error's type."""


class MethodTimeout(RuntimeError):
    pass


def _kill_group(pid: int) -> None:
    """SIGKILL the process group ``pid`` leads (the method and every process it started)."""
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def isolated(fn: Callable, timeout_s: float = TIMEOUT_S) -> Callable:
    """``fn(images, meta)`` run in a forked child that leads its own process group: a method that
    calls ``sys.exit`` or ``os._exit``, crashes or hangs fails that sample only; past ``timeout_s``
    the whole group (with anything the method started) is killed."""
    def run(images, meta):
        rfd, wfd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: compute, send (status, value) back, never return into the caller
            code = 0
            try:
                os.close(rfd)
                os.setpgid(0, 0)
                try:
                    result = ("ok", np.asarray(fn(images, meta)))
                except SystemExit as exc:
                    result = ("err", f"SystemExit: the method called sys.exit({exc.code!r})")
                except BaseException as exc:  # noqa: BLE001 - reported, as in-process errors are
                    result = ("err", f"{type(exc).__name__}: {str(exc).strip()[:300]}")
                try:
                    data = pickle.dumps(result)
                except Exception as exc:  # noqa: BLE001
                    data = pickle.dumps(("err", f"returned something that cannot be sent back ({exc})"))
                with os.fdopen(wfd, "wb") as f:
                    f.write(data)
            except BaseException:  # noqa: BLE001
                code = 1
            finally:
                os._exit(code)
        os.close(wfd)
        try:
            os.setpgid(pid, pid)  # also here: the group exists before any kill, whoever runs first
        except (PermissionError, ProcessLookupError):
            pass
        chunks, deadline = [], time.monotonic() + timeout_s
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([rfd], [], [], left)[0]:
                    _kill_group(pid)
                    raise MethodTimeout(f"timed out after {timeout_s:g} s (its process group was killed)")
                block = os.read(rfd, 1 << 20)
                if not block:
                    break
                chunks.append(block)
        finally:
            os.close(rfd)
            _kill_group(pid)  # what the method left running in its group dies with it
            _, status = os.waitpid(pid, 0)
        if not chunks:
            raise RuntimeError(f"the method's process ended without a result (exit status "
                               f"{os.waitstatus_to_exitcode(status)})")
        kind, value = pickle.loads(b"".join(chunks))
        if kind != "ok":
            raise MethodFailed(value)
        return value
    return run


def shell_runner(template: str, timeout_s: float = TIMEOUT_S) -> Callable:
    """A method that runs ``template`` (with {input}, {output}, optionally {meta}) in a shell, in its
    own process group, killed whole past ``timeout_s``."""
    def run(images, meta):
        with tempfile.TemporaryDirectory(prefix="simscatter-method-") as tmp:
            inp, out, mfile = Path(tmp) / "input.npy", Path(tmp) / "output.npy", Path(tmp) / "meta.json"
            np.save(inp, np.asarray(images, np.float32))
            mfile.write_text(json.dumps(_jsonable_meta(meta), default=str))
            cmd = template.format(input=shlex.quote(str(inp)), output=shlex.quote(str(out)),
                                  meta=shlex.quote(str(mfile)))
            p = subprocess.Popen(cmd, shell=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                 start_new_session=True)
            try:
                stdout, stderr = p.communicate(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                _kill_group(p.pid)
                p.communicate()
                raise MethodTimeout(f"timed out after {timeout_s:g} s (its process group was killed)") from None
            finally:
                _kill_group(p.pid)  # children it left in the background
            if p.returncode != 0:
                tail = (stderr or stdout).strip().splitlines()[-1:] or [""]
                raise RuntimeError(f"command exited with status {p.returncode}: {tail[0][:200]}")
            if not out.is_file():
                raise RuntimeError("command wrote no {output} file")
            return np.load(out, allow_pickle=False)
    return run


LEARNED_PREFIX = "learned:"


def _load_learned(name: str, task: str) -> Method:
    """``learned:PATH``: the weights file's network for ``task`` (descatter, normals), run in-process."""
    path = name[len(LEARNED_PREFIX):]
    if not path:
        raise SpecError(f"method {name!r}: give the weights file, learned:PATH")
    from ..learn.infer import WrongTask, load_weights  # torch only when a network is asked for
    try:
        predictor = load_weights(path, task=task)
    except WrongTask as exc:
        where = "--normals" if task == "normals" else "--method"
        other = "--method" if task == "normals" else "--normals"
        raise SpecError(f"{where} {name}: {exc} (give it to {other})") from None
    return Method(name, "learned", predictor.method)


def load_method(name: str, builtins: dict | None = None, timeout_s: float = TIMEOUT_S,
                task: str | None = None) -> Method:
    """A built-in name, ``learned:PATH``, ``module:function`` or a shell command with {input} and
    {output}; a user's method runs in its own process group with ``timeout_s`` per sample
    (:func:`isolated`). ``task`` of ``learned:`` weights: ``normals`` when ``builtins`` is the normal
    predictors' table (``sfp.PREDICTORS``), else ``descatter``. Raises SpecError (bad input) when it
    cannot be resolved."""
    table = BUILTINS if builtins is None else builtins
    if name in table:
        return Method(name, "builtin", table[name])
    if name.startswith(LEARNED_PREFIX):  # before module:function, which would match it
        if task is None:
            from .sfp import PREDICTORS
            task = "normals" if table is PREDICTORS else "descatter"
        return _load_learned(name, task)
    if "{input}" in name or "{output}" in name:
        if "{input}" not in name or "{output}" not in name:
            raise SpecError(f"method command {name!r} needs both {{input}} and {{output}} placeholders")
        try:
            name.format(input="", output="", meta="")
        except (KeyError, IndexError, ValueError) as exc:
            raise SpecError(f"method command {name!r}: bad placeholder ({exc}); use {{input}}, {{output}}, {{meta}}") from None
        return Method(name, "shell", shell_runner(name, timeout_s))
    if _PY.match(name):
        mod, attr = name.split(":")
        try:
            obj = importlib.import_module(mod)
        except Exception as exc:  # noqa: BLE001 - any import failure is bad input
            raise SpecError(f"method {name!r}: cannot import {mod} ({type(exc).__name__}: {exc})") from None
        for part in attr.split("."):
            obj = getattr(obj, part, None)
            if obj is None:
                raise SpecError(f"method {name!r}: {mod} has no attribute {attr}")
        if not callable(obj):
            raise SpecError(f"method {name!r} is not callable")
        return Method(name, "python", isolated(_wrap_python(obj), timeout_s))
    raise SpecError(f"unknown method {name!r}: use a built-in ({', '.join(table)}), learned:WEIGHTS.pt, "
                    "module:function, or a shell command with {input} and {output}")


def check_output(out, shape: tuple) -> np.ndarray:
    """A method's result as float64 (H, W, C) of the expected shape with finite values, or ValueError."""
    try:
        arr = np.asarray(out, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"returned something that is not a numeric array ({type(out).__name__}: {exc})") from None
    if arr.shape != tuple(shape):
        raise ValueError(f"returned shape {arr.shape}, expected {tuple(shape)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        raise ValueError(f"returned {int(bad.sum())} non-finite values (NaN/Inf)")
    return arr
