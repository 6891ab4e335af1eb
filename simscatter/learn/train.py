"""Training the baseline U-Net on the CPU: seeded, deterministic, resumable; one weights file.

Per epoch every training sample gives one crop (:mod:`.data`'s crop rule), in an order shuffled by
the epoch's own generator ``numpy.random.default_rng([seed, epoch])`` (which also draws the crops),
batches of ``batch`` (the last one may be smaller), Adam (Kingma & Ba, ICLR 2015) at ``lr`` as in
the MuS-Polar3D paper, the task's loss (:mod:`.losses`). The network's initial weights come from
``torch.manual_seed(seed)`` (or from ``init``, a weights file of the same task: fine-tuning, with a
fresh optimizer).

Determinism: ``torch.use_deterministic_algorithms(True)`` (and subnormal numbers flushed to zero,
for speed) while training; the same call (same data,
seed, settings, thread count and torch build) gives the same weights bit for bit.

Resume: after every ``checkpoint_every`` epochs and after the last one, ``<out>.ckpt`` is written
atomically: the model's and the optimizer's state, the epochs done, the losses, torch's RNG state and
the settings. The data generator of epoch e is derived from (seed, e), so it needs no saved state.
Rerunning the same call continues from the checkpoint and ends with the same weights as an
uninterrupted run; a call with more ``epochs`` extends a finished run the same way. A checkpoint of
different settings is refused (delete it to start over). The checkpoint is kept after the run.

The weights file ``out`` (written atomically after the last epoch) is one dict: ``format``,
``version``, ``task``, ``arch`` (what rebuilds the network), ``parameters``, ``features``,
``normalisation``, ``target``, ``output``, ``state_dict``, ``training`` (the settings, the seed, the
dataset and its samples, the epochs done, the mean loss per epoch, the crop rule, the loss) and
``versions``; only tensors, dicts, lists, numbers and strings, so ``torch.load(..., weights_only=True)``
reads it. It holds no time or host: the same call writes the same bytes.
"""
from __future__ import annotations

import contextlib
import io
import math
import platform
import time
from pathlib import Path

import numpy as np

from . import TASKS, WEIGHTS_FORMAT, WEIGHTS_VERSION, require_torch
from .. import __version__
from .._atomic import atomic_write, file_sha256
from ..config import SpecError
from . import data as D

torch = require_torch()

CKPT_FORMAT = "simscatter-learn-checkpoint"
OPTIMIZER = "Adam (betas 0.9, 0.999, eps 1e-8, no weight decay)"


def checkpoint_path(out_path: str | Path) -> Path:
    p = Path(out_path)
    return p.with_name(p.name + ".ckpt")


def _save(obj, path: Path) -> None:
    """torch.save into memory, then an atomic write: the archive's inner folder is then always
    ``archive`` (saved to a path, torch names it after the temporary file), so the bytes repeat."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write(path, buf.getvalue())


def versions() -> dict:
    import scipy
    return {"simscatter": __version__, "torch": str(torch.__version__), "numpy": np.__version__,
            "scipy": scipy.__version__, "python": platform.python_version()}


@contextlib.contextmanager
def _torch_settings(threads: int | None):
    """Deterministic algorithms, denormals flushed to zero (and ``threads``) while training; the
    caller's settings afterwards (torch has no getter for the flush: it goes back to torch's default,
    off). Without the flush, Adam's second moments of tiny gradients turn subnormal and a step on the
    CPU runs up to 40x slower, at random (measured: 0.1-4.8 s for the same epoch)."""
    det, n = torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()
    try:
        torch.use_deterministic_algorithms(True)
        torch.set_flush_denormal(True)
        if threads is not None:
            torch.set_num_threads(threads)
        yield
    finally:
        torch.use_deterministic_algorithms(det)
        torch.set_flush_denormal(False)
        torch.set_num_threads(n)


def _int(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
        raise SpecError(f"--{name} = {v!r} must be an integer >= {lo}")
    return int(v)


def train(dataset_dir, task: str, out_path, *, epochs: int = 20, batch: int = 8, crop: int = 256,
          lr: float = 1e-3, seed: int, width: int | None = None, depth: int | None = None,
          norm: str | None = None, init=None, names=None, split: str = "train", threads: int | None = None,
          log=print, checkpoint_every: int = 1, cache_mb: float = 4096.0) -> list[float]:
    """Train the task's U-Net on the dataset and write the weights to ``out_path`` (module
    docstring). ``width``, ``depth``, ``norm``: None = the defaults (:mod:`.model`), or those of
    ``init``. Returns the mean training loss of every epoch done (resumed ones included)."""
    from .infer import load_weights
    from .losses import DESCATTER_LOSS, NORMAL_LOSS, loss_for
    from .model import DEFAULT_DEPTH, DEFAULT_NORM, DEFAULT_WIDTH, UNet, parameter_count

    if task not in TASKS:
        raise SpecError(f"--task {task!r} must be one of {', '.join(TASKS)}")
    epochs, batch, crop = _int("epochs", epochs, 1), _int("batch", batch, 1), _int("crop", crop, D.MIN_CROP_PX)
    seed, checkpoint_every = _int("seed", seed, 0), _int("checkpoint-every", checkpoint_every, 1)
    if threads is not None:
        threads = _int("threads", threads, 1)
    if isinstance(lr, bool) or not isinstance(lr, (int, float)) or not (math.isfinite(lr) and lr > 0):
        raise SpecError(f"--lr = {lr!r} must be a number > 0")
    out = Path(out_path)
    if out.is_dir():
        raise SpecError(f"--out {out} is a folder: give the weights file's path (e.g. unet.pt)")
    base = None
    if init is not None:
        base = load_weights(init, task=task)
        a = base.info["arch"]
        for key, v in (("width", width), ("depth", depth), ("norm", norm)):
            if v is not None and v != a[key]:
                raise SpecError(f"--{key} {v} differs from --init {init}'s {a[key]}: fine-tuning keeps the network")
        width, depth, norm = a["width"], a["depth"], a["norm"]
    width = DEFAULT_WIDTH if width is None else _int("width", width, 1)
    depth = DEFAULT_DEPTH if depth is None else _int("depth", depth, 1)
    norm = DEFAULT_NORM if norm is None else norm

    data = D.SampleSet(dataset_dir, task, split=split, names=names, cache_mb=cache_mb)
    crop_used = D.effective_crop(crop, data.min_side)
    if crop_used < crop:
        log(f"the smallest sample is {data.min_side} px: crops of {crop_used} px instead of {crop}")
    feats = D.FEATURES[task]
    settings = {"task": task, "dataset": str(Path(dataset_dir).resolve()), "split": split if names is None else None,
                "names": list(data.names), "batch": batch, "crop_px": crop, "crop_used_px": crop_used,
                "lr": float(lr), "seed": seed, "width": width, "depth": depth, "norm": norm,
                "init": None if init is None else str(Path(init).resolve()),
                "init_sha256": None if init is None else file_sha256(Path(init)), "features": list(feats)}

    with _torch_settings(threads):
        torch.manual_seed(seed)
        model = UNet(len(feats), D.OUT_CHANNELS[task], width, depth, norm, residual=task == "descatter")
        if base is not None:
            model.load_state_dict(base.model.state_dict())
        opt = torch.optim.Adam(model.parameters(), lr=float(lr))
        losses: list[float] = []
        ck = checkpoint_path(out)
        if ck.is_file():
            state = _read_checkpoint(ck, settings)
            done = int(state["epochs_done"])
            if done > epochs:
                raise SpecError(f"checkpoint {ck} has {done} epochs done, more than --epochs {epochs} "
                                "(delete it to start over)")
            model.load_state_dict(state["model"])
            opt.load_state_dict(state["optimizer"])
            torch.set_rng_state(state["rng_torch"])
            losses = [float(v) for v in state["losses"]]
            log(f"resuming from {ck}: {done} of {epochs} epochs done")
        loss_fn = loss_for(task)
        for epoch in range(len(losses), epochs):
            t0 = time.perf_counter()
            rng = np.random.default_rng([seed, epoch])
            order = rng.permutation(len(data))
            model.train()
            total = 0.0
            for i in range(0, len(order), batch):
                x, y, m = data.batch(order[i:i + batch], crop_used, rng)
                opt.zero_grad(set_to_none=True)
                loss = loss_fn(model(torch.from_numpy(x)), torch.from_numpy(y), torch.from_numpy(m))
                if not torch.isfinite(loss):
                    raise SpecError(f"the loss became non-finite in epoch {epoch + 1}: lower --lr "
                                    f"(the last checkpoint, if any, is kept)")
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(x)
            losses.append(total / len(order))
            seconds = time.perf_counter() - t0
            if (epoch + 1) % checkpoint_every == 0 or epoch + 1 == epochs:
                _save({"format": CKPT_FORMAT, "settings": settings, "epochs_done": epoch + 1,
                       "losses": list(losses), "model": model.state_dict(), "optimizer": opt.state_dict(),
                       "rng_torch": torch.get_rng_state()}, ck)
            log(f"epoch {epoch + 1}/{epochs}: loss {losses[-1]:.5f} ({seconds:.1f} s, "
                f"{len(order) / seconds:.1f} crops of {crop_used} px per s)")
        training = dict(settings, epochs=epochs, epochs_done=len(losses), losses=list(losses),
                        optimizer=OPTIMIZER, loss=DESCATTER_LOSS if task == "descatter" else NORMAL_LOSS,
                        crop_rule=D.CROP_RULE, threads=torch.get_num_threads(),
                        data_order="numpy.random.default_rng([seed, epoch]) shuffles the samples, one crop each")
        weights = {"format": WEIGHTS_FORMAT, "version": WEIGHTS_VERSION, "task": task, "arch": model.arch(),
                   "parameters": parameter_count(model), "features": list(feats), "normalisation": D.NORMALISATION,
                   "target": D.TARGETS[task],
                   "output": "(H, W, 4) clipped to [0, 1]" if task == "descatter" else
                             "(H, W, 3) unit normals, camera frame (x right, y up, z towards the camera)",
                   "state_dict": model.state_dict(), "training": training, "versions": versions()}
        _save(weights, out)
    return losses


def _read_checkpoint(ck: Path, settings: dict) -> dict:
    from .infer import load_archive
    try:
        state = load_archive(ck, "checkpoint")
    except SpecError as exc:
        raise SpecError(f"{exc}; delete it to start over") from None
    if not isinstance(state, dict) or state.get("format") != CKPT_FORMAT:
        raise SpecError(f"checkpoint {ck}: not a simscatter training checkpoint; delete it to start over")
    old = state.get("settings", {})
    diff = sorted(k for k in set(old) | set(settings) if old.get(k) != settings.get(k))
    if diff:
        k = diff[0]
        raise SpecError(f"checkpoint {ck} was written by a different run ({k}: {old.get(k)!r} there, "
                        f"{settings.get(k)!r} now); delete it to start over")
    return state
