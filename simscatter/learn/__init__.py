"""A baseline network for the twin's data: a small U-Net trained on the CPU with PyTorch (the
optional extra ``learn``: ``pip install -e '.[learn]'``).

- :mod:`.model`: the U-Net (Ronneberger, Fischer & Brox, MICCAI 2015) and its parameter count;
- :mod:`.data`: samples of a dataset in the MuS-Polar3D layout, the input features, training crops;
- :mod:`.losses`: the descattering loss 10 L1 + (1 - SSIM) + 10 TV and the masked cosine normal loss;
- :mod:`.train`: seeded, deterministic, resumable training; one weights file;
- :mod:`.infer`: ``load_weights(path) -> Predictor`` for whole-frame inference;
- ``python -m simscatter.learn train ...`` (:mod:`.__main__`): the command line.

Nothing here imports torch at import time of ``simscatter.learn`` itself; the modules that need it
call :func:`require_torch`, which raises :class:`~simscatter.config.SpecError` with the install
hint when it is missing. This package imports only numpy, scipy, torch and simscatter's numpy
layers (``config``, ``polar``, ``_atomic``, ``writers``), never the renderer or the suites.
"""
from __future__ import annotations

from ..config import SpecError

INSTALL_HINT = "PyTorch is not installed: pip install -e '.[learn]'"

#: the two tasks a network is trained for
TASKS = ("descatter", "normals")

#: what the weights file's ``format`` key holds (infer.load_weights refuses anything else)
WEIGHTS_FORMAT = "simscatter-learn-weights"
WEIGHTS_VERSION = 1


def require_torch():
    """The ``torch`` module, or SpecError with the one-line install hint."""
    try:
        import torch
    except ImportError:
        raise SpecError(INSTALL_HINT) from None
    return torch


def torch_available() -> bool:
    try:
        require_torch()
    except SpecError:
        return False
    return True
