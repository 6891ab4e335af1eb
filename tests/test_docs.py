"""The documentation against the code: every simscatter command and flag the README and
docs/commands.md show exists (their `--help` is run), every make target they name exists, every
page they link exists, and the keys docs/ states are the code's: the key tables (the .mat keys, the
sidecar, every scene key with its range and default) are what ``make docs`` generates from the code
(simscatter/_docs.py), the EXR channels and truth maps are named in their sections."""
from __future__ import annotations

import ast
import dataclasses
import io
import re
import shlex
import shutil
from pathlib import Path

import numpy as np
import pytest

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
    rows = re.findall(r"^\| `simscatter ([a-z0-9]+)` \|", README.read_text(), re.M)
    assert sorted(rows) == sorted(main.commands)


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


# ---------------------------------------------------------------------------------- generated tables

OUTPUT = ROOT / "docs" / "output-formats.md"


def test_the_key_tables_are_what_make_docs_generates():
    """The .mat keys and the sidecar (docs/output-formats.md) and every scene key (docs/scene-file.md)
    are the tables simscatter/_docs.py generates from the code; generating them checks each table's
    keys against what the code writes (the tests below break that check on purpose)."""
    from simscatter import _docs
    pages = _docs.generate()
    assert sorted(pages) == sorted(ROOT / p for p in _docs.PAGES)
    for path, text in pages.items():
        assert path.read_text() == text, f"{path.relative_to(ROOT)} differs from the code's tables: run `make docs`"


def test_a_scene_key_without_a_doc_is_refused(monkeypatch):
    from simscatter import _docs, config

    @dataclasses.dataclass(frozen=True)
    class TankWithANewKey(config.TankSpec):
        new_key_m: float = config.spec_field(0.0, 1.0, default=0.0)

    monkeypatch.setitem(config._SECTIONS, "tank", TankWithANewKey)
    with pytest.raises(_docs.DocsMismatch, match=r"scene keys without a doc .*TankWithANewKey\): tank\.new_key_m$"):
        _docs.generate()


def test_a_key_written_and_not_documented_is_refused(monkeypatch):
    from simscatter import _docs, products
    from simscatter.writers import mus_polar3d, sidecar
    monkeypatch.setattr(mus_polar3d, "mat_arrays", lambda cap: {**products.mat_arrays(cap), "NewKey": np.zeros(2)})
    with pytest.raises(_docs.DocsMismatch, match=r"^\.mat keys without a row in .*MAT_TABLE.*: NewKey$"):
        _docs.generate()
    monkeypatch.undo()
    monkeypatch.setattr(sidecar, "KEY_TABLE", tuple(r for r in sidecar.KEY_TABLE if r[0] not in ("mesh", "truth")))
    with pytest.raises(_docs.DocsMismatch, match=r"^sidecar keys without a row in .*KEY_TABLE: mesh, truth$"):
        _docs.generate()


def test_a_key_documented_and_not_written_is_refused(monkeypatch):
    from simscatter import _docs, products
    from simscatter.writers import sidecar
    monkeypatch.setattr(sidecar, "KEY_TABLE", sidecar.KEY_TABLE + (("gone", "a key the sidecar does not have"),))
    with pytest.raises(_docs.DocsMismatch, match=r"^sidecar keys documented in .* the code does not write: gone$"):
        _docs.generate()
    monkeypatch.setattr(products, "MAT_TABLE", products.MAT_TABLE + (("depth", "H x W float32", "twice"),))
    with pytest.raises(_docs.DocsMismatch, match=r"\.mat keys documented twice in .*: depth$"):
        _docs.mat_table()


def test_make_docs_rewrites_only_the_generated_regions(tmp_path):
    """A hand-edited table is put back and the prose around it kept; a marker without its pair, a
    region naming no table, a table without a region or in two are refused."""
    from simscatter import _docs
    for rel in _docs.PAGES:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(ROOT / rel, tmp_path / rel)
    scene = tmp_path / "docs" / "scene-file.md"
    good = scene.read_text()
    assert "| `spp` | [1, 1048576] | 64 |" in good
    scene.write_text(good.replace("| `spp` | [1, 1048576] | 64 |", "| `spp` | [1, 1048576] | 32 |")
                     .replace("# The scene file", "# The scene file, edited"))
    assert _docs.main(tmp_path) == 0
    assert scene.read_text() == good.replace("# The scene file", "# The scene file, edited")
    scene.write_text(good.replace("<!-- generated: scene-keys [render] -->\n", ""))
    with pytest.raises(_docs.DocsMismatch, match="without its"):
        _docs.generate(tmp_path)
    scene.write_text(good.replace("scene-keys [render]", "scene-keys [rendering]"))
    with pytest.raises(_docs.DocsMismatch, match=r"no table named 'scene-keys \[rendering\]'"):
        _docs.generate(tmp_path)
    region = re.search(r"<!-- generated: scene-keys \[render\] -->\n.*?<!-- end generated -->\n", good, re.S)[0]
    scene.write_text(good.replace(region, ""))
    with pytest.raises(_docs.DocsMismatch, match=r"tables with no region in .*: scene-keys \[render\]"):
        _docs.generate(tmp_path)
    scene.write_text(good + "\n" + region)
    with pytest.raises(_docs.DocsMismatch, match=r"tables in more than one region: scene-keys \[render\]"):
        _docs.generate(tmp_path)


def test_exr_and_truth_keys_are_the_writers():
    from simscatter._docs import probe_capture
    from simscatter.writers import exr, truth
    cap = probe_capture()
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


# ---------------------------------------------------------------------------------- scene file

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
