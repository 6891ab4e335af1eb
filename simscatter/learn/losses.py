"""The training losses of the MuS-Polar3D paper's baselines (torch tensors, batch-first).

- Descattering: ``10 L1 + (1 - SSIM) + 10 TV`` of the prediction J against ``CleanWater``:
  L1 the mean absolute error; SSIM of Wang, Bovik, Sheikh & Simoncelli, "Image quality assessment:
  from error visibility to structural similarity", IEEE TIP 13(4) 2004, with their settings for data
  in [0, 1]: an 11 x 11 Gaussian window of sigma 1.5 px, C1 = (0.01)^2, C2 = (0.03)^2, weighted
  (population) moments, the map over the "valid" window positions (no padding, as their reference
  code's ``filter2(..., 'valid')``) averaged over positions and channels; TV the anisotropic total
  variation, mean |J[y, x+1] - J[y, x]| + mean |J[y+1, x] - J[y, x]| (Rudin, Osher & Fatemi 1992).
- Normals: the masked cosine loss, the mean over the mask pixels of the batch of 1 - <n_hat, n>
  with n_hat the prediction divided by its norm (floored at 1e-8) and n the unit ground truth.
"""
from __future__ import annotations

from . import require_torch

torch = require_torch()
F = torch.nn.functional

SSIM_WINDOW_PX = 11
SSIM_SIGMA_PX = 1.5
SSIM_C1 = 0.01 ** 2
SSIM_C2 = 0.03 ** 2
W_L1, W_SSIM, W_TV = 10.0, 1.0, 10.0
DESCATTER_LOSS = "10 L1 + (1 - SSIM) + 10 TV (SSIM: 11x11 Gaussian, sigma 1.5, C1 = 0.01^2, C2 = 0.03^2)"
NORMAL_LOSS = "mean over the mask pixels of 1 - <n_hat, n> (masked cosine loss)"


def gaussian_1d(size: int = SSIM_WINDOW_PX, sigma: float = SSIM_SIGMA_PX, dtype=None):
    """The normalised sampled Gaussian (size,), centre at (size - 1) / 2; its outer product with
    itself is the 2-D window."""
    r = torch.arange(size, dtype=torch.float64) - (size - 1) / 2.0
    g = torch.exp(-(r ** 2) / (2.0 * sigma ** 2))
    return (g / g.sum()).to(dtype or torch.get_default_dtype())


def _filter(x, g):
    """Separable 'valid' Gaussian filtering of (B, C, H, W), per channel."""
    c = x.shape[1]
    k = g.numel()
    x = F.conv2d(x, g.view(1, 1, 1, k).expand(c, 1, 1, k), groups=c)
    return F.conv2d(x, g.view(1, 1, k, 1).expand(c, 1, k, 1), groups=c)


def ssim(x, y, data_range: float = 1.0):
    """Mean SSIM of (B, C, H, W) ``x`` against ``y`` (H, W >= 11): over the valid positions, the
    channels and the batch (module docstring)."""
    if min(x.shape[-2:]) < SSIM_WINDOW_PX:
        raise ValueError(f"SSIM needs at least {SSIM_WINDOW_PX} x {SSIM_WINDOW_PX} px, got {tuple(x.shape[-2:])}")
    g = gaussian_1d(dtype=x.dtype).to(x.device)
    c1, c2 = SSIM_C1 * data_range ** 2, SSIM_C2 * data_range ** 2
    mx, my = _filter(x, g), _filter(y, g)
    vx = _filter(x * x, g) - mx * mx
    vy = _filter(y * y, g) - my * my
    cxy = _filter(x * y, g) - mx * my
    smap = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return smap.mean()


def total_variation(x):
    """mean |horizontal differences| + mean |vertical differences| of (B, C, H, W)."""
    return (x[..., :, 1:] - x[..., :, :-1]).abs().mean() + (x[..., 1:, :] - x[..., :-1, :]).abs().mean()


def descatter_loss(pred, target):
    """10 L1 + (1 - SSIM) + 10 TV (module docstring); a scalar tensor."""
    return W_L1 * (pred - target).abs().mean() + W_SSIM * (1.0 - ssim(pred, target)) + W_TV * total_variation(pred)


def normal_loss(pred, target, mask):
    """Mean over the mask pixels of 1 - <n_hat, n>: ``pred``, ``target`` (B, 3, H, W), ``mask``
    (B, H, W) bool. A batch without mask pixels gives 0 (and no gradient)."""
    n_hat = pred / pred.norm(dim=1, keepdim=True).clamp_min(1e-8)
    cos = (n_hat * target).sum(dim=1)
    m = mask.to(pred.dtype)
    return ((1.0 - cos) * m).sum() / m.sum().clamp_min(1.0)


def loss_for(task: str):
    """``fn(pred, target, mask)`` of the task."""
    if task == "descatter":
        return lambda pred, target, mask: descatter_loss(pred, target)
    if task == "normals":
        return normal_loss
    raise ValueError(f"unknown task {task!r}")
