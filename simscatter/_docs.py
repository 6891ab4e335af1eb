"""The key tables of docs/, generated from the code that defines the keys (``make docs``, i.e.
``python -m simscatter._docs``): every scene key with its range, default and meaning (the field
metadata of :mod:`simscatter.config`), the ``.mat`` keys (:data:`simscatter.products.MAT_TABLE` and
:data:`simscatter.separation.MAT_TABLE`) and the sidecar keys
(:data:`simscatter.writers.sidecar.KEY_TABLE`).

A table lies in its page between ``<!-- generated: NAME -->`` and ``<!-- end generated -->``; only
those regions are rewritten, the prose around them is the page's own. Before a table is written its
keys are checked against what the code writes: a key written and not documented, documented and not
written, or a scene key without a ``doc`` is a :class:`DocsMismatch` that names it.
tests/test_docs.py holds every page equal to its regenerated text.
"""
from __future__ import annotations

import ast
import dataclasses
import inspect
import io
import math
import re
import sys
import textwrap
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
#: the pages that hold generated regions (every table must lie in exactly one of them)
PAGES = ("docs/output-formats.md", "docs/scene-file.md")
END = "<!-- end generated -->"
_REGION = re.compile(r"^<!-- generated: (?P<name>[^\n]+?) -->\n(?P<body>.*?)^<!-- end generated -->$", re.M | re.S)


class DocsMismatch(Exception):
    """The code and a generated table disagree (a key without its row, a row without its key)."""


def markdown_table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _ticked(keys: str) -> str:
    return ", ".join(f"`{k}`" for k in keys.split())


def _keys(table) -> list[str]:
    return [k for row in table for k in row[0].split()]


def _same_keys(what: str, documented: list[str], actual: set[str], where: str) -> None:
    """Refuse a key documented twice, written and not documented, or documented and not written."""
    twice = sorted({k for k in documented if documented.count(k) > 1})
    missing, extra = sorted(actual - set(documented)), sorted(set(documented) - actual)
    problems = [f"{what} without a row in {where}: {', '.join(missing)}"] if missing else []
    problems += [f"{what} documented in {where} that the code does not write: {', '.join(extra)}"] if extra else []
    problems += [f"{what} documented twice in {where}: {', '.join(twice)}"] if twice else []
    if problems:
        raise DocsMismatch("; ".join(problems))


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


def _default(f: dataclasses.Field) -> str:
    if f.default is not dataclasses.MISSING:
        return _fmt(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return _fmt(f.default_factory())
    return "required"


def scene_table(section: str, cls) -> str:
    """One ``[section]``'s table: key | range / choices | default | meaning, in the dataclass's order."""
    fields = dataclasses.fields(cls)
    undocumented = [f.name for f in fields if not f.metadata.get("doc")]
    if undocumented:
        raise DocsMismatch(f"scene keys without a doc (spec_field(..., doc=...) in simscatter/config.py "
                           f"{cls.__name__}): {', '.join(f'{section}.{n}' for n in undocumented)}")
    return markdown_table(("key", "range / choices", "default", "meaning"),
                          [(f"`{f.name}`", _range(f.metadata), _default(f), f.metadata["doc"]) for f in fields])


# ---------------------------------------------------------------------------------- .mat keys

def probe_capture(h: int = 6, w: int = 8):
    """The least a :func:`simscatter.writers.mus_polar3d.mat_bytes` call reads: which keys it
    writes does not depend on the values."""
    rng = np.random.default_rng(0)
    n = np.zeros((h, w, 3))
    n[..., 2] = 1.0
    gt = SimpleNamespace(normal_cam=n, mask=np.ones((h, w), bool), depth_m=np.full((h, w), 0.3))
    return SimpleNamespace(name="Doc_front_1", images=rng.uniform(0.1, 0.9, (h, w, 4)).astype(np.float32),
                           clean_images=rng.uniform(0.1, 0.9, (h, w, 4)).astype(np.float32), ground_truth=gt,
                           metadata={"material": {"ior": 1.52}, "scene": {"tank": {"water_ior": 1.3347}}},
                           separation=None)


def mat_table() -> str:
    """The ``.mat``'s table; its keys are those ``mat_bytes`` writes plus the separated images'."""
    import scipy.io

    from . import products, separation
    from .writers.mus_polar3d import mat_bytes
    table = products.MAT_TABLE + separation.MAT_TABLE
    written = {k for k in scipy.io.loadmat(io.BytesIO(mat_bytes(probe_capture()))) if not k.startswith("__")}
    _same_keys(".mat keys", _keys(table), written | set(separation.KEYS),
               "simscatter/products.py MAT_TABLE (or separation.MAT_TABLE)")
    return markdown_table(("key", "shape, dtype", "definition"), [(_ticked(k), s, d) for k, s, d in table])


# ---------------------------------------------------------------------------------- sidecar keys

def sidecar_built_keys() -> set[str]:
    """The keys of the dict literal :func:`simscatter.writers.sidecar.sample_sidecar` returns (read
    from its source: building one needs a whole capture)."""
    from .writers import sidecar
    fn = ast.parse(textwrap.dedent(inspect.getsource(sidecar.sample_sidecar))).body[0]
    returns = [n for n in ast.walk(fn) if isinstance(n, ast.Return)]
    if len(returns) != 1 or not isinstance(returns[0].value, ast.Dict) or \
            not all(isinstance(k, ast.Constant) for k in returns[0].value.keys):
        raise DocsMismatch("sample_sidecar must return one dict literal with constant keys "
                           "(its keys are read from its source to check the sidecar's table)")
    return {k.value for k in returns[0].value.keys}


def sidecar_table() -> str:
    """The sidecar's table; its keys are those of ``sample_sidecar`` plus ``LATER_KEYS``."""
    from .writers import sidecar
    _same_keys("sidecar keys", _keys(sidecar.KEY_TABLE), sidecar_built_keys() | set(sidecar.LATER_KEYS),
               "simscatter/writers/sidecar.py KEY_TABLE")
    return markdown_table(("key", "what"), [(_ticked(k), w) for k, w in sidecar.KEY_TABLE])


# ---------------------------------------------------------------------------------- pages

def tables() -> dict[str, str]:
    """{region name: its Markdown}: every generated table, each checked against the code."""
    from . import config
    out = {"mat-keys": mat_table(), "sidecar-keys": sidecar_table()}
    for section, cls in config._SECTIONS.items():
        out[f"scene-keys [{section}]"] = scene_table(section, cls)
    return out


def render(text: str, generated: dict[str, str], page: str = "page") -> tuple[str, list[str]]:
    """``text`` with every generated region's body replaced (a blank line closes each table before
    its end marker, so no Markdown renderer reads the marker as a row); returns it and the regions
    found, in order."""
    found: list[str] = []

    def body(m: re.Match) -> str:
        name = m["name"]
        if name not in generated:
            raise DocsMismatch(f"{page}: no table named '{name}' is generated (known: {', '.join(generated)})")
        found.append(name)
        return f"<!-- generated: {name} -->\n{generated[name]}\n{END}"

    out = _REGION.sub(body, text)
    if text.count("<!-- generated:") != len(found) or text.count(END) != len(found):
        raise DocsMismatch(f"{page}: a '<!-- generated: NAME -->' marker without its '{END}' (or the reverse)")
    return out, found


def generate(root: Path = ROOT) -> dict[Path, str]:
    """{page: its text with every table regenerated}; each table in exactly one region of one page."""
    generated = tables()
    out, seen = {}, []
    for rel in PAGES:
        path = root / rel
        out[path], found = render(path.read_text(), generated, rel)
        seen += found
    twice = sorted({n for n in seen if seen.count(n) > 1})
    unplaced = sorted(set(generated) - set(seen))
    problems = [f"tables in more than one region: {', '.join(twice)}"] if twice else []
    if unplaced:
        problems.append(f"tables with no region in {', '.join(PAGES)}: {', '.join(unplaced)} (add "
                        f"'<!-- generated: NAME -->' ... '{END}' where each belongs)")
    if problems:
        raise DocsMismatch("; ".join(problems))
    return out


def main(root: Path = ROOT) -> int:
    """Rewrite the pages whose tables differ from the code's; 1 (and nothing written) on a mismatch."""
    try:
        pages = generate(root)
    except DocsMismatch as e:
        print(f"make docs: error: {e}", file=sys.stderr)
        return 1
    for path, text in pages.items():
        if path.read_text() != text:
            path.write_text(text)
            print(f"rewrote {path.relative_to(root)}")
    print("docs: the generated tables are the code's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
