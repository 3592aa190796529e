"""The README's tour and every guide page, run as a user would run them: every
``.venv/bin/workbench`` line of a page's ``sh`` blocks, in order, in an empty folder beside
``sample_logs/`` (one folder per page, so each page stands on its own)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PAGES = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs" / "guide").glob("*.md"))]

# what a page's commands must have made, beyond exit code 0
MADE = {
    "docs/guide/learning.md": (
        "camp/datasets/ds/lerobot/meta/info.json",
        "camp/models/dagger-gru/metrics.json",
        "rigs/datasets/rig/lerobot/meta/info.json",
        "back/runs/lerobot-field-1-rig.mcap",
        "lerobot.rrd",
    ),
    "docs/guide/live.md": ("ros2/workbench_msgs/package.xml", "layout.json", "live.mcap"),
    "docs/guide/analysis.md": ("camp/reports/report/report.html", "vi.png", "vib.png", "run.rrd"),
    "docs/guide/field-logs.md": ("saved.mcap", "imu.mcap", "pieces/field1_2.mcap"),
    "docs/guide/simulation.md": ("k-fitted.toml", "rig-twin.mcap"),
    "README.md": ("field1.rrd", "camp/datasets/ds/info.json"),
}


def page_commands(page: str) -> list[list[str]]:
    text = (ROOT / page).read_text()
    out = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        for line in block.splitlines():
            line = re.sub(r"\s+#.*$", "", line).strip()
            if line.startswith(".venv/bin/workbench"):
                out.append(shlex.split(line)[1:])
    return out


def test_the_pages_show_every_command() -> None:
    from workbench.cli import build_parser  # noqa: PLC0415

    shown = {c[0] for page in PAGES for c in page_commands(page) if not c[0].startswith("-")}
    commands = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    assert set(commands.choices) - shown <= {"demo"}  # demo runs in test_cli
    assert len(page_commands("README.md")) >= 8
    assert len((ROOT / "README.md").read_text().splitlines()) <= 150
    for page in PAGES[1:]:
        assert page_commands(page), f"{page} has no commands a test runs"
        assert f"]({page})" in (ROOT / "README.md").read_text(), f"the README does not point to {page}"


# The pages are run by two files, so that pytest-xdist (--dist loadfile) puts them on both
# workers: the learning guide and the README here, the other guides in test_guides.py.
HERE = ["README.md", "docs/guide/learning.md"]


@pytest.mark.parametrize("page", HERE)
def test_every_command_of_a_page_runs(page: str, tmp_path: Path) -> None:
    run_page(page, tmp_path)


def run_page(page: str, tmp_path: Path) -> None:
    """Every workbench command of ``page``, in order, in ``tmp_path`` (beside ``sample_logs/``)."""
    (tmp_path / "sample_logs").symlink_to(ROOT / "sample_logs")
    (tmp_path / "examples").symlink_to(ROOT / "examples")  # the data set specs a page exports with
    for argv in page_commands(page):
        p = subprocess.run(
            [sys.executable, "-m", "workbench.cli", *argv],
            cwd=tmp_path,
            env={**os.environ, "WORKBENCH_CACHE": str(tmp_path / "cache")},  # a URI's copies: here, not in ~
            check=False,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert p.returncode == 0, f"{page}: workbench {shlex.join(argv)}\n{p.stdout[-2000:]}\n{p.stderr[-2000:]}"
        assert "Traceback" not in p.stderr, argv
    for made in MADE.get(page, ()):
        assert (tmp_path / made).is_file(), f"{page}: no {made}"
