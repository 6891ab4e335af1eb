"""Shared fixtures: the shipped scenes' paths, a CLI runner, a scene-file factory, the variant, and
Dr.Jit's JIT variant for the tests that need one: the ``jit`` fixture ((mi, dr) of it) and the
``requires_jit`` marker, with one policy: where only the scalar fallback exists (no libLLVM >= 16)
they are skipped, with that reason."""
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parent.parent
QUICK = ROOT / "scenes" / "quick.toml"
DEFAULT = ROOT / "scenes" / "mus_polar3d.toml"


def pytest_configure(config):
    config.addinivalue_line("markers", "requires_jit: needs the LLVM or CUDA variant (skipped in the scalar fallback)")


JIT_REASON = "needs a JIT variant (LLVM or CUDA); the scalar fallback renders with volpath (see `simscatter info`)"


def _jit_or_skip():
    from simscatter.render import variant as v
    info = v.setup()
    if not info.is_jit:
        pytest.skip(JIT_REASON)
    return info


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    if item.get_closest_marker("requires_jit") is not None:
        _jit_or_skip()


@pytest.fixture(scope="session")
def jit():
    """The JIT variant, set up: ``jit.mi``, ``jit.dr``, ``jit.variant`` (its name), ``jit.info``."""
    info = _jit_or_skip()
    import drjit as dr
    import mitsuba as mi
    return SimpleNamespace(mi=mi, dr=dr, variant=info.variant, info=info)


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return ROOT


@pytest.fixture(scope="session")
def quick_scene() -> Path:
    """scenes/quick.toml: the default rig at 64 x 54 px, 16 spp, the sphere, noise off."""
    return QUICK


@pytest.fixture(scope="session")
def default_scene() -> Path:
    """scenes/mus_polar3d.toml: the default rig."""
    return DEFAULT


@pytest.fixture(scope="session")
def cli():
    """``cli(args)``: run ``simscatter args`` in-process (click's CliRunner); returns the click Result."""
    from click.testing import CliRunner

    from simscatter.cli import main

    def run(args, **kwargs):
        return CliRunner().invoke(main, [str(a) for a in args], **kwargs)
    return run


@pytest.fixture()
def scene_file(tmp_path):
    """``scene_file(body, name="t", base=QUICK, path=None)``: write a scene TOML that starts from
    ``base`` and adds ``body`` (TOML tables); returns its path (in the test's tmp_path by default)."""
    count = [0]

    def make(body: str = "", name: str = "t", base=QUICK, path=None) -> Path:
        count[0] += 1
        p = Path(path) if path is not None else tmp_path / f"scene{count[0]}.toml"
        p.write_text(f'base = "{base}"\nname = "{name}"\n{body}')
        return p
    return make


@pytest.fixture(scope="session")
def variant():
    from simscatter.render import variant as v
    return v.setup()


@pytest.fixture()
def quick_spec():
    from simscatter.config import load_scene
    return load_scene(QUICK)
