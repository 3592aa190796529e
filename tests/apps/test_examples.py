"""The example scripts run on a real campaign and produce what they say."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from analysis.api import open_campaign, open_run
from analysis.frames import AnalysisError
from sims.sweep import sweep
from workbench.core.config import Config

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ex")
    sweep("field-1", root, Config(), backend="physics", progress=False)
    sweep("field-2", root, Config(), backend="physics", progress=False)
    return root


def test_dse_max_table_example(small_campaign: Path, tmp_path: Path) -> None:
    out = tmp_path / "t.csv"
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "dse_max_table.py"), str(small_campaign), "--csv", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    lines = out.read_text().splitlines()
    assert lines[0].startswith("run_id,slope_kind,dse_max") and len(lines) == 3


def test_overlay_attitude_example(small_campaign: Path, tmp_path: Path) -> None:
    runs = sorted((small_campaign / "runs").glob("*.mcap"))
    png = tmp_path / "att.png"
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "overlay_attitude.py"), str(runs[0]), str(runs[1]), "--out", str(png)],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_scripting_api(small_campaign: Path) -> None:
    camp = open_campaign(small_campaign)
    runs = camp.runs()
    assert len(runs) == 2 and camp.catalog().height == 2
    run = runs[0]
    assert "/imu" in run.topics() and run.run_id.startswith("field-")
    imu = run.imu()
    assert {"roll", "pitch", "yaw", "alpha_z", "jerk_x"} <= set(imu.columns)
    assert run.dse()["dse"].max() < 7.26 and run.peaks().values["DSE (max)"] > 0
    with pytest.raises(AnalysisError, match="not a campaign"):
        open_campaign(small_campaign / "runs")
    with pytest.raises(AnalysisError, match="no such run"):
        open_run(small_campaign / "nope.mcap")


def test_test_day_example(tmp_path: Path) -> None:
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "test_day.py"), str(tmp_path / "day")],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "robot_0.mcap, robot_1.mcap" in res.stdout and "logger.csv" in res.stdout
    # the logger's clock runs 42.5 s off the robot's: found within its interval (about 1 ms)
    found = re.search(r"clock offset ([+-][0-9.]+) s \+- ([0-9.]+) ms", res.stdout)
    assert found and abs(float(found[1]) - 42.5) <= max(2e-3, 3e-3 * float(found[2])), res.stdout
    assert "no motion to align on" in res.stdout  # the parked vehicle, refused with its reason
    camp = tmp_path / "campaign" / "runs"
    assert (camp / "field-robot.mcap").is_file() and (camp / "field-parked.mcap").is_file()
