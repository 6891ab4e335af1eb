"""The package's import graph (every ``import`` statement, lazy ones inside functions included, read
with ``ast``): the layers of docs/architecture.md hold, and the modules form no import cycle."""
from __future__ import annotations

import ast
from pathlib import Path


PKG = Path(__file__).resolve().parent.parent / "simscatter"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.with_suffix("").relative_to(PKG.parent).parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _targets(module: str, node) -> list[str]:
    """The simscatter modules an import statement of ``module`` names (a package if not a module)."""
    names = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names if a.name.split(".")[0] == "simscatter"]
    else:
        if node.level:
            pkg = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
            base = ".".join(pkg[:len(pkg) - node.level + 1] + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        if base.split(".")[0] != "simscatter":
            return []
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    out = []
    for n in names:
        while n not in MODULES:
            n = n.rsplit(".", 1)[0]
        out.append(n)
    return out


def import_graph() -> dict[str, set[str]]:
    g = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                g[m].update(t for t in _targets(m, node) if t != m)
    return g


def cycles(g: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def _edges_into(g, src_prefix: str, dst_prefixes: tuple[str, ...]) -> list[tuple[str, str]]:
    return sorted((a, b) for a, ts in g.items() if a.startswith(src_prefix) for b in ts
                  if any(b == d or b.startswith(d + ".") for d in dst_prefixes))


def test_the_graph_sees_lazy_imports():
    """Not vacuous: a lazy import inside a function is an edge (cli imports object_view only there)."""
    g = import_graph()
    assert "simscatter.object_view" in g["simscatter.cli"]
    assert "simscatter.products" in g["simscatter.writers.mus_polar3d"]
    assert cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [{"a", "b"}]


def test_writers_import_only_the_data_layers():
    """The file formats import neither the evaluation suite, nor the capture, nor what renders."""
    g = import_graph()
    up = ("simscatter.descatter", "simscatter.capture", "simscatter.simulate", "simscatter.render",
          "simscatter.sweep", "simscatter.separation", "simscatter.cli")
    assert _edges_into(g, "simscatter.writers", up) == []
    assert _edges_into(g, "simscatter.priors", up) == []


def test_learn_builds_on_the_numpy_layers_and_only_it_imports_torch():
    """The baseline network (simscatter.learn) imports numpy layers and the file formats, never the
    renderer, the capture or the suites; the evaluation reaches it lazily (``learned:`` in
    descatter.methods); torch is imported only inside simscatter.learn."""
    g = import_graph()
    up = ("simscatter.render", "simscatter.simulate", "simscatter.capture", "simscatter.sweep",
          "simscatter.descatter", "simscatter.separation", "simscatter.validate", "simscatter.calibrate",
          "simscatter.table3", "simscatter.export", "simscatter.bench", "simscatter.cli")
    assert _edges_into(g, "simscatter.learn", up) == []
    assert ("simscatter.descatter.methods", "simscatter.learn.infer") in _edges_into(g, "simscatter.descatter",
                                                                                    ("simscatter.learn",))
    for node in ast.parse(MODULES["simscatter.descatter.methods"].read_text()).body:  # lazily: not at module level
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            assert not any(t.startswith("simscatter.learn") for t in _targets("simscatter.descatter.methods", node))
    torch_users = set()
    for m, p in MODULES.items():
        for node in ast.walk(ast.parse(p.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            if any(n.split(".")[0] == "torch" for n in names):
                torch_users.add(m)
    assert torch_users and all(m.startswith("simscatter.learn") for m in torch_users), torch_users
    assert "simscatter.learn" in torch_users  # require_torch, the one import everything goes through


def test_only_render_imports_mitsuba_and_drjit():
    bad = []
    for m, p in MODULES.items():
        if m.startswith("simscatter.render"):
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            bad += [(m, n) for n in names if n.split(".")[0] in ("mitsuba", "drjit")]
    assert bad == []


def test_no_import_cycle_at_module_level():
    """Module-level imports only (what Python runs on import)."""
    g = {m: set() for m in MODULES}
    for m, p in MODULES.items():
        for node in ast.parse(p.read_text()).body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                g[m].update(t for t in _targets(m, node) if t != m)
    assert cycles(g) == []


def test_no_import_cycle_with_lazy_imports():
    assert cycles(import_graph()) == []
