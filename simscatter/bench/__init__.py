"""The benchmarks (``python -m simscatter.bench``, ``make bench``; figures in BENCHMARKS.md) and the
prepared GPU check (``python -m simscatter.bench.gpu_check``, ``make gpu-check``).

- :mod:`.cli`: the command line and the capture benchmark (one capture against a naive capture, the
  phase function's cost, the veiling light, the samplers' noise), the integrator, dose-series and
  sweep benchmarks;
- :mod:`.quality`: every setting and preset against the converged reference windows; :mod:`.references`
  renders those windows;
- :mod:`.pretrain`: pretraining throughput, full frames against crops;
- :mod:`.learn`: the learning benchmark (render, train and score the baseline U-Net);
- :mod:`.table3_sensitivity`: Table III's raw scores and DCP / Retinex margins against the rig's
  assumptions, one at a time;
- :mod:`.gpu_check`: the prepared check of a GPU variant.

Nothing here writes into the package's data (``simscatter/render/data``) unless asked with
``--record`` (``--record-reference`` for the GPU check's stored values).
"""
from __future__ import annotations

import subprocess
from pathlib import Path


def code_commit() -> str:
    """The checkout's short commit (``unknown`` outside a git checkout): what a record was made with."""
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
