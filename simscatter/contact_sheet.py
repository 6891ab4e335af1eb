"""One PNG that shows a capture at a glance (``simscatter render --sheet``, ``make demo``): for the
turbid sample and its clean reference, the four analyzer images, DoP and AoP, beside the normal
map and the object mask of the ground truth (matplotlib, Agg; saved without metadata, so the same
images give the same bytes)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .polar import aolp, dolp, stokes_from_images

ANGLES = ("I0", "I45", "I90", "I135")


def _plt():
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError("the contact sheet needs matplotlib (pip install 'simscatter[plot]')") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def panels(images: np.ndarray) -> list[tuple[str, np.ndarray, dict]]:
    """(title, image, imshow options) of the four angles, DoP and AoP of (H, W, 4) images in [0, 1]."""
    s = stokes_from_images(np.asarray(images, np.float64))
    out = [(a, images[..., i], {"cmap": "gray", "vmin": 0.0, "vmax": 1.0}) for i, a in enumerate(ANGLES)]
    out.append(("DoP", dolp(s), {"cmap": "viridis", "vmin": 0.0, "vmax": 0.5}))
    out.append(("AoP [deg]", np.degrees(aolp(s)), {"cmap": "twilight", "vmin": 0.0, "vmax": 180.0}))
    return out


def write(path: str | Path, sample, clean, title: str = "") -> Path:
    """Write the sheet of capture ``sample`` (turbid) and ``clean`` (its clean reference; may be the
    same capture) to ``path`` atomically; returns the path."""
    from ._atomic import atomic_path
    plt = _plt()
    rows = [(f"{sample.metadata['dose_ml']:g} ml", sample.images), ("clean water", clean.images)]
    gt = sample.ground_truth
    fig, axes = plt.subplots(2, 7, figsize=(24, 7.4))
    for r, (label, imgs) in enumerate(rows):
        for c, (name, img, opts) in enumerate(panels(imgs)):
            ax = axes[r, c]
            im = ax.imshow(img, interpolation="nearest", **opts)
            ax.set_title(f"{label}: {name}", fontsize=10)
            if name in ("DoP", "AoP [deg]"):
                fig.colorbar(im, ax=ax, fraction=0.046, pad=0.02)
    normal = np.where(gt.mask[..., None], 0.5 * (np.asarray(gt.normal_cam, float) + 1.0), 0.0)
    axes[0, 6].imshow(np.clip(normal, 0, 1), interpolation="nearest")
    axes[0, 6].set_title("normals (camera frame, (n + 1) / 2)", fontsize=10)
    axes[1, 6].imshow(gt.mask, cmap="gray", interpolation="nearest")
    axes[1, 6].set_title(f"mask ({gt.mask.mean():.1%} of the frame)", fontsize=10)
    for ax in axes.ravel():
        ax.set_xticks([])
        ax.set_yticks([])
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, metadata={"Software": None}, format="png")
    plt.close(fig)
    return path
