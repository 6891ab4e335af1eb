from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenes" / "quick.toml"
DEFAULT = ROOT / "scenes" / "mus_polar3d.toml"


@pytest.fixture(scope="session")
def variant():
    from simscatter.render import variant as v
    return v.setup()


@pytest.fixture()
def quick_spec():
    from simscatter.config import load_scene
    return load_scene(QUICK)
