"""A small U-Net (Ronneberger, Fischer & Brox, "U-Net: Convolutional Networks for Biomedical Image
Segmentation", MICCAI 2015), written for this package.

Per level: two 3x3 convolutions (padding 1, so sizes are kept, unlike the paper's unpadded ones),
each followed by a normalisation and a ReLU. The normalisation is GroupNorm by default (Wu & He,
ECCV 2018, gcd(8, channels) groups): it normalises each image by itself, so training and inference
compute the same function; BatchNorm (Ioffe & Szegedy, ICML 2015) is the option ``norm="batch"``,
but its running statistics from a few hundred steps of small batches of crops did not carry over to
whole frames here (measured on a 306 x 256 preview twin after 30 steps: normals 85 deg mean error
with BatchNorm against 23 deg with GroupNorm, descattering below the raw data's PSNR). Down: 2x2 max pooling, channels doubled per level (``width``,
2 ``width``, ..., 2^depth ``width`` at the bottleneck). Up: a 2x2 transposed convolution with stride
2 halving the channels (the paper's "up-convolution"), concatenated with the encoder's features of
that level (the skip connection), then the level's two convolutions. A 1x1 convolution gives the
output channels. With ``residual`` the network predicts a correction added to the first
``out_channels`` input channels (the descattering net starts near the identity; residual learning
as in Zhang et al., "Beyond a Gaussian Denoiser", IEEE TIP 26(7) 2017).

Any H x W: the input is padded on the bottom and right (edge values repeated) to a multiple of
2^depth px and the output cropped back, so full frames (1224 x 1024) run as they are.
"""
from __future__ import annotations

import math

from . import require_torch

torch = require_torch()
nn = torch.nn
F = torch.nn.functional

NORMS = ("batch", "group")

#: the defaults, sized for 2 CPU cores (docs/learning.md gives the parameter count and speed)
DEFAULT_WIDTH = 24
DEFAULT_DEPTH = 4
DEFAULT_NORM = "group"
MAX_DEPTH = 6


def _norm(kind: str, channels: int):
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    return nn.GroupNorm(math.gcd(8, channels), channels)


class DoubleConv(nn.Module):
    """(conv 3x3 -> norm -> ReLU) x 2."""

    def __init__(self, c_in: int, c_out: int, norm: str):
        super().__init__()
        self.body = nn.Sequential(
            nn.Conv2d(c_in, c_out, 3, padding=1, bias=False), _norm(norm, c_out), nn.ReLU(inplace=True),
            nn.Conv2d(c_out, c_out, 3, padding=1, bias=False), _norm(norm, c_out), nn.ReLU(inplace=True))

    def forward(self, x):
        return self.body(x)


class UNet(nn.Module):
    """``in_channels`` -> ``out_channels`` at the input's H x W (module docstring)."""

    def __init__(self, in_channels: int, out_channels: int, width: int = DEFAULT_WIDTH,
                 depth: int = DEFAULT_DEPTH, norm: str = DEFAULT_NORM, residual: bool = False):
        super().__init__()
        check_arch(in_channels, out_channels, width, depth, norm, residual)
        self.in_channels, self.out_channels = in_channels, out_channels
        self.width, self.depth, self.norm, self.residual = width, depth, norm, residual
        ch = [width * 2 ** i for i in range(depth + 1)]
        self.down = nn.ModuleList([DoubleConv(in_channels, ch[0], norm)]
                                  + [DoubleConv(ch[i - 1], ch[i], norm) for i in range(1, depth + 1)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(ch[i], ch[i - 1], 2, stride=2) for i in range(depth, 0, -1)])
        self.dec = nn.ModuleList([DoubleConv(2 * ch[i - 1], ch[i - 1], norm) for i in range(depth, 0, -1)])
        self.head = nn.Conv2d(ch[0], out_channels, 1)

    def forward(self, x):
        h, w = x.shape[-2:]
        m = 2 ** self.depth
        ph, pw = (-h) % m, (-w) % m
        y = F.pad(x, (0, pw, 0, ph), mode="replicate") if ph or pw else x
        skips = []
        for i, block in enumerate(self.down):
            if i:
                y = F.max_pool2d(y, 2)
            y = block(y)
            skips.append(y)
        skips.pop()  # the bottleneck's own output is not a skip
        for up, dec in zip(self.up, self.dec):
            y = dec(torch.cat([skips.pop(), up(y)], dim=1))
        y = self.head(y)[..., :h, :w]
        if self.residual:
            y = y + x[:, :self.out_channels]
        return y

    def arch(self) -> dict:
        """What :func:`build` needs to make this network again (stored in the weights file)."""
        return {"in_channels": self.in_channels, "out_channels": self.out_channels, "width": self.width,
                "depth": self.depth, "norm": self.norm, "residual": self.residual}


def check_arch(in_channels, out_channels, width, depth, norm, residual) -> None:
    from ..config import SpecError
    for key, v, lo in (("in_channels", in_channels, 1), ("out_channels", out_channels, 1), ("width", width, 1),
                       ("depth", depth, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise SpecError(f"{key} = {v!r} must be an integer >= {lo}")
    if depth > MAX_DEPTH:
        raise SpecError(f"depth = {depth} must be <= {MAX_DEPTH} (levels of 2x2 pooling)")
    if norm not in NORMS:
        raise SpecError(f"norm = {norm!r} must be one of {', '.join(NORMS)}")
    if residual and in_channels < out_channels:
        raise SpecError(f"a residual network needs in_channels >= out_channels ({in_channels} < {out_channels})")


def build(arch: dict) -> UNet:
    """A UNet from :meth:`UNet.arch`'s dict."""
    return UNet(int(arch["in_channels"]), int(arch["out_channels"]), int(arch["width"]), int(arch["depth"]),
                str(arch["norm"]), bool(arch["residual"]))


def parameter_count(model) -> int:
    """The number of trainable parameters (weights and biases, normalisation scales and shifts)."""
    return int(sum(p.numel() for p in model.parameters() if p.requires_grad))
