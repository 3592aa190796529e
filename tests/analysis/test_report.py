"""The campaign report: markdown and HTML, every figure loads in headless Chromium."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import polars as pl
import pytest

from analysis.frames import AnalysisError
from analysis.report import write_report
from ingest.runner import ingest
from sims.sweep import sweep
from workbench.core.config import Config

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rep")
    cfg = Config()
    sweep("paper-500", root, cfg, backend="physics", workers=2, limit=8, progress=False)
    sweep("field-1", root, cfg, backend="physics", progress=False)
    ingest([str(ROOT / "sample_logs" / "field-1")], root, progress=False)
    return write_report(root, cfg)


def test_report_files_and_figures(report: Path) -> None:
    md = (report / "report.md").read_text()
    assert "Table VI of the field runs" in md and "field-1-rig against field-1-s0-physics" in md
    pngs = sorted(p.name for p in report.glob("*.png"))
    campaign = ["compare-field-1-rig.png", "dse.png", "paths.png", "success.png"]
    assert set(campaign) <= set(pngs)
    per_run = [p for p in pngs if p.startswith("run-")]
    assert "run-field-1-rig.png" in per_run and "run-field-1-s0-physics.png" in per_run
    html = (report / "report.html").read_text()
    assert html.count("data:image/png;base64,") == len(pngs)
    assert 'src="' + "success.png" not in html  # self-contained: no external files
    assert "## Index of runs" in md and "integrity/field-1-rig.json" in md
    assert (report / "integrity" / "field-1-rig.json").is_file()
    cat = pl.read_parquet(report.parents[1] / "catalog.parquet")
    rig = cat.filter(pl.col("run_id") == "field-1-rig")
    assert rig.height == 1 and rig["dse_max"][0] > 0  # the report fills the field runs' DSE max


def _browser_check(html: Path, profile: Path) -> int:
    """Open the report in headless Chromium: every image decodes, no console error; the count."""
    assert CHROMIUM is not None
    res = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--enable-logging=stderr",
            "--v=0",
            f"--user-data-dir={profile}",
            "--virtual-time-budget=5000",
            "--dump-dom",
            html.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    loaded = re.search(r'data-images-loaded="(\d+)"', res.stdout)
    total = re.search(r'data-images-total="(\d+)"', res.stdout)
    assert loaded and total, res.stderr[-500:]
    console = [ln for ln in res.stderr.splitlines() if "CONSOLE" in ln and ("ERROR" in ln or "Uncaught" in ln)]
    assert not console, console
    assert int(loaded.group(1)) == int(total.group(1)) > 0
    return int(total.group(1))


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_every_figure_loads_in_headless_chromium(report: Path, tmp_path: Path) -> None:
    assert _browser_check(report / "report.html", tmp_path / "profile") == len(list(report.glob("*.png")))


def test_a_field_only_campaign_gets_per_run_figures(tmp_path: Path) -> None:
    ingest([str(ROOT / "sample_logs")], tmp_path, progress=False)
    out = write_report(tmp_path, Config())
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert {"run-field-1-rig.png", "run-field-2-rig.png", "run-field-3-rig.png", "dse.png", "paths.png"} <= set(pngs)
    md = (out / "report.md").read_text()
    assert "DSE max" in md and "no odometry or GNSS, so no trajectory" in md
    if CHROMIUM is not None:
        assert _browser_check(out / "report.html", tmp_path / "profile") == len(pngs)


def test_report_of_an_empty_campaign_is_one_clear_error(tmp_path: Path) -> None:
    (tmp_path / "runs").mkdir()
    with pytest.raises(AnalysisError, match="no runs"):
        write_report(tmp_path, Config())
