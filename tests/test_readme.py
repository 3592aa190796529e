"""The README's command examples, run as a user would run them: every line of its first
``.venv/bin/workbench`` block, in order, in an empty folder beside ``sample_logs/``."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def readme_commands() -> list[list[str]]:
    text = (ROOT / "README.md").read_text()
    block = text.split("## What you can do today", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    out = []
    for line in block.splitlines():
        line = re.sub(r"\s+#.*$", "", line).strip()
        if line.startswith(".venv/bin/workbench"):
            out.append(shlex.split(line)[1:])
    return out


def test_readme_lists_the_commands() -> None:
    cmds = readme_commands()
    assert len(cmds) >= 20
    from workbench.cli import build_parser  # noqa: PLC0415

    shown = {c[0] for c in cmds if not c[0].startswith("-")}
    commands = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    assert set(commands.choices) - shown <= {"demo"}  # demo runs in test_cli


def test_every_readme_example_runs(tmp_path: Path) -> None:
    (tmp_path / "sample_logs").symlink_to(ROOT / "sample_logs")
    for argv in readme_commands():
        p = subprocess.run(
            [sys.executable, "-m", "workbench.cli", *argv],
            cwd=tmp_path,
            check=False,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 0, f"workbench {shlex.join(argv)}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
        assert "Traceback" not in p.stderr, argv
    assert (tmp_path / "camp" / "datasets" / "ds" / "lerobot" / "meta" / "info.json").is_file()
    assert (tmp_path / "ros2" / "workbench_msgs" / "package.xml").is_file()
    assert (tmp_path / "camp" / "reports" / "report" / "report.html").is_file()
