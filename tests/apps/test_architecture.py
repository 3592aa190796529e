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


# The one list of imports that wait for their function (ruff's PLC0415 elsewhere): modules whose
# import costs time a caller that does not use them should not pay (measured on this machine,
# `python -c "import X"`: torch 2-7 s, rerun and matplotlib 1-3 s, polars about 1 s, numba,
# sqlglot, pyarrow, scipy 0.5-0.7 s), optional extras a bare install lacks, and, reached through
# first-party modules that import them at the top, or named here. The command line's handlers import their
# command's modules when the command runs (workbench/cli/), so `workbench --help` stays quick.
DEFERRED = {
    "torch": "2-7 s; the model extra",
    "onnx": "the model extra",
    "onnxruntime": "the model extra",
    "rerun": "1-3 s; the viz extra",
    "matplotlib": "1-3 s; only when a figure is drawn",
    "polars": "about 1 s; only for frames",
    "pyarrow": "about 0.6 s; Parquet and stores",
    "scipy": "about 0.6 s",
    "numba": "compiles kernels on import",
    "sqlglot": "about 0.7 s; the catalogue filter",
    "tqdm": "progress bars, only on long work",
    "pybullet": "the physics backend",
    "ray": "the ray extra",
    "rosbags": "the ingest extra",
    "pyulog": "the ingest extra",
    "pymavlink": "the ingest and live extras",
    "imufusion": "the ingest extra",
    "serial": "the live extra",
    "foxglove": "the live extra",
    # first-party, named: every command imports workbench.results (its parser lists the specs),
    # and the fixed runs' process pool and sim writer would add about 34 ms to each start-up
    "workbench.behaviour": "the simulator's fixed runs, for `results equivalence` and `results check`",
}


def _top_imports(path: Path, mods: dict[str, Path]) -> set[str]:
    out: set[str] = set()
    for node in ast.parse(path.read_text()).body:
        for n in node.body if isinstance(node, ast.Try) else [node]:
            if isinstance(n, ast.Import):
                out.update(a.name for a in n.names)
            elif isinstance(n, ast.ImportFrom) and n.module and n.level == 0:
                out.add(n.module)
                out.update(f"{n.module}.{a.name}" for a in n.names if f"{n.module}.{a.name}" in mods)
    return out


def test_imports_wait_only_for_what_costs_time() -> None:
    mods: dict[str, Path] = {}
    for pkg in ("workbench", "ingest", "analysis", "sims"):
        for p in (ROOT / pkg).rglob("*.py"):
            mods[".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = p
    memo: dict[str, bool] = {}

    def costly(name: str, seen: frozenset[str] = frozenset()) -> bool:
        if any(name == d or name.startswith(d + ".") for d in DEFERRED):
            return True
        parts = name.split(".")
        for i in range(1, len(parts) + 1):  # importing a.b.c runs a and a.b too
            key = ".".join(parts[:i])
            if key not in mods or key in seen:
                continue
            if key not in memo:
                memo[key] = any(costly(d, seen | {key}) for d in _top_imports(mods[key], mods))
            if memo[key]:
                return True
        return False

    bad = []
    for name, p in mods.items():
        if name.startswith("workbench.cli"):
            continue
        tree = ast.parse(p.read_text())
        guarded = {
            id(k) for t in ast.walk(tree) if isinstance(t, ast.Try) for k in ast.walk(t)
        }  # optional, and its fallback
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for n in ast.walk(fn):
                if not isinstance(n, ast.Import | ast.ImportFrom) or id(n) in guarded:
                    continue
                if isinstance(n, ast.ImportFrom):
                    sub = f"{n.module}.{n.names[0].name}"
                    target = sub if sub in mods else str(n.module)
                else:
                    target = n.names[0].name
                if not costly(target):
                    bad.append(f"{p.relative_to(ROOT)}:{n.lineno} imports {target} in {fn.name}()")
    assert not bad, "import these at the top (nothing in DEFERRED is behind them): " + "; ".join(bad)
