"""Where the shipped scenes/ and materials/ live (package data when installed, else the checkout),
and the benchmarks' records in ``simscatter/render/data``."""
from __future__ import annotations

from importlib import resources
from pathlib import Path


def data_dir(kind: str) -> Path:
    """``kind`` is "scenes" or "materials"."""
    try:
        p = Path(str(resources.files(f"simscatter._{kind}")))
        if p.is_dir():
            return p
    except (ModuleNotFoundError, TypeError):
        pass
    return Path(__file__).resolve().parent.parent / kind


def recorded(name: str) -> dict | None:
    """A JSON record of ``simscatter/render/data`` (written by ``bench --record``), None if absent."""
    import json
    try:
        return json.loads((resources.files("simscatter.render") / "data" / name).read_text())
    except FileNotFoundError:
        return None
