"""The evaluation's figures (matplotlib, Agg): metric-vs-dose curves and per-sample error heat maps.
PNGs are saved without metadata (no Software/date text), so the same inputs give the same bytes."""
from __future__ import annotations

from pathlib import Path

import numpy as np

HEAT_MAX_DEG = 50.0  # the authors' error maps: jet, 0-50 deg
PNG_META = {"Software": None}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _label(m):
    from .methods import LABELS
    return LABELS.get(m, m)


def _save(fig, path: Path) -> None:
    fig.savefig(path, dpi=100, metadata=PNG_META)
    _plt().close(fig)


def metrics_vs_dose(path: Path, res, img_agg: list) -> None:
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for ax, (key, title) in zip(axes.ravel(), (("psnr_mask_db", "PSNR in the mask [dB]"), ("ssim_mask", "SSIM in the mask"),
                                               ("psnr_frame_db", "PSNR over the frame [dB]"), ("ssim_frame", "SSIM over the frame"))):
        for m in res.methods:
            pts = [(r["dose_ml"], r[key]) for r in img_agg if r["method"] == m and r["dose_index"] != "all" and r["n_ok"]]
            if pts:
                x, y = zip(*sorted(pts))
                ax.plot(x, y, "o-", label=_label(m))
        ax.set_xlabel("emulsion dose [ml]")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    if axes[0, 0].get_legend_handles_labels()[0]:  # nothing plotted when every sample failed
        axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def normal_vs_dose(path: Path, res, nrm_agg: list) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for pr in res.predictors:
        for m in res.methods:
            pts = [(r["dose_ml"], r["mae_deg"]) for r in nrm_agg
                   if r["predictor"] == pr and r["input"] == m and r["dose_index"] != "all" and r["n_ok"]]
            if pts:
                x, y = zip(*sorted(pts))
                ax.plot(x, y, "o-", label=f"{pr} <- {_label(m)}")
    ax.set_xlabel("emulsion dose [ml]")
    ax.set_ylabel("mean angular error [deg]")
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)


def heatmap(path: Path, s, outputs: dict, normals: dict, gt_n: np.ndarray, res) -> None:
    """Row 1: CleanWater and each method's mean intensity; row 2: |output - CleanWater| (mean over
    the angles); row 3 per predictor: the normal angular error map of each input (0-50 deg, jet)."""
    from .metrics import angular_error_deg
    plt = _plt()
    methods = [m for m in res.methods if m in outputs]
    rows = 2 + len(res.predictors)
    cols = 1 + len(methods)
    fig, axes = plt.subplots(rows, cols, figsize=(2.2 * cols, 2.0 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    axes[0, 0].imshow(s.clean.mean(axis=-1), cmap="gray", vmin=0, vmax=1)
    axes[0, 0].set_title("CleanWater", fontsize=8)
    axes[1, 0].imshow(s.images.mean(axis=-1), cmap="gray", vmin=0, vmax=1)
    axes[1, 0].set_title(f"input {s.dose_ml:g} ml", fontsize=8)
    for j, m in enumerate(methods, start=1):
        out = np.clip(outputs[m], 0, 1)
        axes[0, j].imshow(out.mean(axis=-1), cmap="gray", vmin=0, vmax=1)
        axes[0, j].set_title(_label(m), fontsize=8)
        axes[1, j].imshow(np.abs(out - s.clean).mean(axis=-1), cmap="magma", vmin=0, vmax=0.5)
        axes[1, j].set_title("|error|", fontsize=8)
    for i, pr in enumerate(res.predictors, start=2):
        axes[i, 0].set_title(f"{pr}: normal error", fontsize=8)
        hm = None
        for j, m in enumerate(methods, start=1):
            if (pr, m) in normals:
                e = np.where(s.mask, angular_error_deg(normals[(pr, m)], gt_n), np.nan)
                hm = axes[i, j].imshow(np.clip(e, 0, HEAT_MAX_DEG), cmap="jet", vmin=0, vmax=HEAT_MAX_DEG)
                axes[i, j].set_title(f"{_label(m)} {np.nanmean(e):.1f} deg", fontsize=7)
        if hm is not None:
            fig.colorbar(hm, ax=axes[i, 0], fraction=0.5, label="deg")
    fig.suptitle(s.name, fontsize=9)
    fig.tight_layout()
    _save(fig, path)
