"""The documentation against the code: every simscatter command and flag the README and
docs/commands.md show exists (their `--help` is run), every make target they name exists, every
page they link exists, and the keys docs/ states (the .mat keys, the sidecar, EXR channels, the truth
maps, every scene key with its range and default) are the code's."""
from __future__ import annotations

import ast
import dataclasses
import io
import math
import re
import shlex
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.io

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, ROOT / "BENCHMARKS.md", *DOCS]


def code_blocks(path: Path) -> list[str]:
    return re.findall(r"```(?:sh|bash)\n(.*?)```", path.read_text(), re.S)


def shell_commands(path: Path) -> list[list[str]]:
    """The command lines of a page's sh blocks: continuation lines joined, comments dropped."""
    out = []
    for block in code_blocks(path):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            if line and not line.startswith("#"):
                out.append(shlex.split(line))
    return out


def simscatter_calls(path: Path) -> list[tuple[str, list[str]]]:
    calls = []
    for argv in shell_commands(path):
        if argv and Path(argv[0]).name == "simscatter" and len(argv) > 1:
            calls.append((argv[1], [a.split("=")[0] for a in argv[2:] if a.startswith("--")]))
    return calls


def table_rows(path: Path, header: str) -> list[list[str]]:
    """The rows of the Markdown table whose header row starts with ``header`` (cells stripped)."""
    lines = path.read_text().splitlines()
    start = next(i for i, l in enumerate(lines) if l.startswith(header))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip().strip("|").split("|")])
    return rows


def ticked(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


# ---------------------------------------------------------------------------------- commands

def test_the_readme_shows_commands_and_is_short():
    calls = simscatter_calls(README)
    assert {"render", "sweep", "evaluate", "export"} <= {c for c, _ in calls}
    assert len(README.read_text().splitlines()) <= 200


@pytest.mark.parametrize("page", [README, ROOT / "docs" / "commands.md", ROOT / "BENCHMARKS.md"],
                         ids=lambda p: p.name)
def test_every_command_and_flag_shown_exists(page, cli):
    calls = simscatter_calls(page)
    assert calls, f"{page.name} shows no simscatter command"
    for cmd, flags in calls:
        r = cli([cmd, "--help"])
        assert r.exit_code == 0, f"{page.name}: simscatter {cmd} --help: {r.output}"
        for f in flags:
            assert re.search(rf"(^|[\s,]){re.escape(f)}([\s,=]|$)", r.output, re.M), \
                f"{page.name}: simscatter {cmd} has no option {f}"


def test_flags_named_in_the_readmes_text_exist(cli):
    """Inline `--flag` mentions outside the code blocks belong to some command."""
    from simscatter.cli import main
    options = {o for c in main.commands.values() for p in c.params for o in p.opts}
    text = re.sub(r"```.*?```", "", README.read_text(), flags=re.S)
    named = {m for span in ticked(text) for m in re.findall(r"(--[a-z][a-z-]*)", span)}
    assert named, "the README's text names no flag: the check would be vacuous"
    assert named - options - {"--help"} == set()


def test_every_command_has_a_line_in_the_readme_table():
    from simscatter.cli import main
    rows = table_rows(README, "| command |")
    assert sorted(ticked(r[0])[0].split()[1] for r in rows) == sorted(main.commands)


def test_make_targets_named_exist():
    targets = set(re.findall(r"^([a-z][a-z-]*):", (ROOT / "Makefile").read_text(), re.M))
    named = {argv[1] for p in PAGES for argv in shell_commands(p) if argv[:1] == ["make"] and len(argv) > 1}
    named |= set(re.findall(r"`make ([a-z-]+)`", README.read_text()))
    assert named and named <= targets, named - targets


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_relative_links_resolve(page):
    links = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
    missing = [l for l in links if "://" not in l and not (page.parent / l).exists()]
    assert missing == []


def test_the_readme_links_every_docs_page():
    linked = {(README.parent / l).resolve() for l in re.findall(r"\]\(([^)#\s]+)", README.read_text())}
    assert {p.resolve() for p in DOCS} <= linked


# ---------------------------------------------------------------------------------- formats

OUTPUT = ROOT / "docs" / "output-formats.md"


def _fake_capture(h=6, w=8):
    rng = np.random.default_rng(0)
    n = np.zeros((h, w, 3))
    n[..., 2] = 1.0
    gt = SimpleNamespace(normal_cam=n, mask=np.ones((h, w), bool), depth_m=np.full((h, w), 0.3))
    return SimpleNamespace(name="Doc_front_1", images=rng.uniform(0.1, 0.9, (h, w, 4)).astype(np.float32),
                           clean_images=rng.uniform(0.1, 0.9, (h, w, 4)).astype(np.float32), ground_truth=gt,
                           metadata={"material": {"ior": 1.52}, "scene": {"tank": {"water_ior": 1.3347}}},
                           separation=None)


def test_mat_keys_table_is_what_the_writer_writes():
    from simscatter.separation import KEYS
    from simscatter.writers.mus_polar3d import mat_bytes
    written = {k for k in scipy.io.loadmat(io.BytesIO(mat_bytes(_fake_capture()))) if not k.startswith("__")}
    documented = {k for r in table_rows(OUTPUT, "| key | shape, dtype |") for k in ticked(r[0])}
    assert documented == written | set(KEYS)


def test_sidecar_table_is_the_sidecars_keys():
    from simscatter.writers import sidecar
    fn = next(n for n in ast.walk(ast.parse(Path(sidecar.__file__).read_text()))
              if isinstance(n, ast.FunctionDef) and n.name == "sample_sidecar")
    ret = next(n for n in ast.walk(fn) if isinstance(n, ast.Return))
    built = {k.value for k in ret.value.keys}
    documented = {k for r in table_rows(OUTPUT, "| key | what |") for k in ticked(r[0])}
    assert documented == built | set(sidecar.LATER_KEYS)   # the later stages' keys (sidecar.add)


def test_exr_and_truth_keys_are_the_writers():
    from simscatter.writers import exr, truth
    cap = _fake_capture()
    text = OUTPUT.read_text()
    exr_part = text[text.index("## EXR files"):text.index("## The truth maps")]
    truth_part = text[text.index("## The truth maps"):text.index("## Conventions")]
    gt = cap.ground_truth
    channels = set(exr.stokes_channels(np.zeros((6, 8, 4)), gt.depth_m, gt.normal_cam, gt.mask))
    channels |= set(exr.normal_channels(gt.normal_cam, gt.mask))
    assert channels <= set(ticked(exr_part))
    maps = truth.TruthMaps(t=np.ones((6, 8)), t_clean=np.ones((6, 8)), B=np.zeros((6, 8, 4)),
                           mask=np.ones((6, 8), bool), t_object=np.ones((6, 8)))
    with np.load(io.BytesIO(truth.truth_bytes(maps))) as z:
        stored = set(z.files)
    assert stored <= set(ticked(truth_part)) and truth.TRUTH_DIR in truth_part


# ---------------------------------------------------------------------------------- scene keys

def _fmt(v) -> str:
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:g}"
    if isinstance(v, list):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return f'"{v}"' if isinstance(v, str) else str(v)


def _range(meta) -> str:
    if meta.get("choices"):
        return ", ".join(f"`{c}`" for c in meta["choices"])
    if meta.get("lo") is None and meta.get("hi") is None:
        return ""
    return f"[{_fmt(meta['lo'])}, {_fmt(meta['hi'])}]" + (f", {meta['length']} entries" if meta.get("length") else "")


def test_scene_file_tables_are_the_configs_keys_ranges_and_defaults():
    from simscatter import config
    page = ROOT / "docs" / "scene-file.md"
    text = page.read_text()
    for sec, cls in config._SECTIONS.items():
        part = text[text.index(f"### `[{sec}]`"):]
        lines = part.splitlines()
        i = next(k for k, l in enumerate(lines) if l.startswith("| key |"))
        rows = []
        for line in lines[i + 2:]:
            if not line.startswith("|"):
                break
            rows.append([c.strip() for c in line.strip().strip("|").split("|")])
        documented = {ticked(r[0])[0]: r for r in rows}
        fields = {f.name: f for f in dataclasses.fields(cls)}
        assert set(documented) == set(fields), f"[{sec}]"
        for name, f in fields.items():
            d = f.default if f.default is not dataclasses.MISSING else \
                f.default_factory() if f.default_factory is not dataclasses.MISSING else None
            assert documented[name][1] == _range(f.metadata), f"{sec}.{name} range"
            assert documented[name][2] == ("required" if d is None else _fmt(d)), f"{sec}.{name} default"


def test_the_base_rule_the_scene_page_states_holds(tmp_path):
    """docs/scene-file.md: a base is merged table by table; relative paths resolve against the named file."""
    from simscatter.config import load_scene
    from simscatter.medium import curve_path
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "base.toml").write_text(f'base = "{ROOT / "scenes" / "mus_polar3d.toml"}"\nname = "b"\n'
                                   '[medium]\nturbidity_curve = "curve.csv"\n')
    (tmp_path / "top.toml").write_text('base = "sub/base.toml"\nname = "t"\n[render]\nspp = 3\n')
    spec = load_scene(tmp_path / "top.toml")
    assert spec.render.spp == 3 and spec.render.seed == 0  # the other [render] keys stay the base's
    assert curve_path(spec) == tmp_path / "curve.csv"  # against top.toml's folder, not sub/ that holds the key


def test_the_tests_the_docs_cite_exist():
    """docs/guarantees.md names the test that holds each guarantee: those tests (and files) exist."""
    tests = ROOT / "tests"
    defined = {n.name for p in tests.glob("test_*.py") for n in ast.walk(ast.parse(p.read_text()))
               if isinstance(n, ast.FunctionDef)}
    modules = {p.stem for p in tests.glob("test_*.py")}
    cited = {t for p in PAGES for t in re.findall(r"\btest_[a-z0-9_]+", p.read_text())}
    assert len(cited - modules) >= 10  # guarantees.md alone cites more than ten
    assert cited - modules - defined == set()
    files = {f for p in PAGES for f in re.findall(r"tests/test_[a-z0-9_]+\.py", p.read_text())}
    assert {f for f in files if not (ROOT / f).is_file()} == set()
