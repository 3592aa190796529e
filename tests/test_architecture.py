"""The three layers hold: nothing imports backwards, and the core stays free of pybullet and torch."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# package -> top-level modules it must not import
FORBIDDEN = {
    "workbench/core": {
        "sims",
        "ingest",
        "analysis",
        "workbench.cli",
        "workbench.model",
        "workbench.viz",
        "workbench.demo",
        "pybullet",
        "torch",
    },
    "ingest": {"sims", "analysis", "workbench.cli", "workbench.model", "workbench.viz", "workbench.demo"},
    "analysis": {"sims", "ingest", "workbench.cli", "workbench.model", "workbench.viz", "workbench.demo"},
    "sims": {"analysis", "workbench.cli", "workbench.model", "workbench.viz", "workbench.demo"},
    # the two apps beside the CLI use the stages, never the CLI, the demo or each other
    "workbench/model": {"workbench.cli", "workbench.demo", "workbench.viz"},
    "workbench/viz": {"workbench.cli", "workbench.demo", "workbench.model"},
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
