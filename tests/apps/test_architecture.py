"""The three layers hold: nothing imports backwards, and the core stays free of pybullet and torch."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# package -> top-level modules it must not import
APPS = {
    "workbench.cli",
    "workbench.model",
    "workbench.viz",
    "workbench.demo",
    "workbench.live",
    "workbench.twin",
    "workbench.interop",
    "workbench.results",
}
FORBIDDEN = {
    "workbench/core": {"sims", "ingest", "analysis", "pybullet", "torch", *APPS},
    "ingest": {"sims", "analysis", *APPS},
    "analysis": {"sims", "ingest", *APPS},
    "sims": {"analysis", *APPS},
    # the apps beside the CLI use the stages, never the CLI or the demo; model and viz never each
    # other; live shows what it records with viz's blueprint, and nothing uses live
    "workbench/model": {"workbench.cli", "workbench.demo", "workbench.viz", "workbench.live"},
    "workbench/viz": {"workbench.cli", "workbench.demo", "workbench.model", "workbench.live"},
    "workbench/live": {"workbench.cli", "workbench.demo", "workbench.model"},
}


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


def test_no_layer_imports_backwards() -> None:
    bad = []
    for pkg, forbidden in FORBIDDEN.items():
        files = list((ROOT / pkg).rglob("*.py"))
        assert files, pkg
        for f in files:
            for name in imports(f):
                if any(name == x or name.startswith(x + ".") for x in forbidden):
                    bad.append(f"{f.relative_to(ROOT)} imports {name}")
    assert not bad, bad


def test_untrusted_data_is_never_unpickled_or_evaluated() -> None:
    for pkg in ("workbench", "ingest", "analysis", "sims"):
        for f in (ROOT / pkg).rglob("*.py"):
            for name in imports(f):
                assert name not in ("pickle", "marshal", "shelve"), f
            text = f.read_text()
            assert not re.search(r"(?<![\w.])eval\(", text), f  # the builtin; Module.eval() is fine
            for call in re.findall(r"torch\.load\(([^)]*)\)", text):
                assert "weights_only=True" in call, f


def _module_graph() -> dict[str, set[str]]:
    """First-party module -> the first-party modules it imports (lazy imports included)."""
    mods: dict[str, Path] = {}
    for pkg in ("workbench", "ingest", "analysis", "sims"):
        for p in (ROOT / pkg).rglob("*.py"):
            name = ".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            mods[name] = p
    graph: dict[str, set[str]] = {}
    for name, p in mods.items():
        deps: set[str] = set()
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    deps.add(sub if sub in mods else node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        graph[name] = {d for d in deps if d in mods and d != name}
    return graph


def test_no_import_cycle() -> None:
    graph = _module_graph()
    cycles: list[list[str]] = []
    state: dict[str, int] = {}  # 1 on the path, 2 done
    path: list[str] = []

    def visit(v: str) -> None:
        state[v] = 1
        path.append(v)
        for w in sorted(graph[v]):
            if state.get(w) == 1:
                cycles.append([*path[path.index(w) :], w])
            elif w not in state:
                visit(w)
        path.pop()
        state[v] = 2

    for v in sorted(graph):
        if v not in state:
            visit(v)
    assert not cycles, "import cycles (a lazy import hides one too): " + "; ".join(" -> ".join(c) for c in cycles)
