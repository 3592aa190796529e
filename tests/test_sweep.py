"""Sweeps: presets, idempotent resumable tasks, the catalogue, and the Ray executor."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest

from sims.scenario import FIELD_PRESETS, preset_scenario, preset_size
from sims.sweep import summary, sweep
from workbench.core.config import Config
from workbench.core.errors import ScenarioError


def test_paper_500_covers_every_condition_and_slope_kind(config: Config) -> None:
    assert preset_size("paper-500") == 500
    runs = [preset_scenario("paper-500", i, config) for i in range(500)]
    combos = {(s.condition, s.slope_kind) for s in runs}
    assert len(combos) == 60
    assert all(0 <= s.slope_deg <= 20 for s in runs)
    assert len({s.name for s in runs}) == 500


def test_field_presets_are_the_papers_scenarios(config: Config) -> None:
    for name, (cond, kind, slope, _) in FIELD_PRESETS.items():
        sc = preset_scenario(name, 0, config)
        assert (sc.condition, sc.slope_kind, sc.slope_deg, sc.ground) == (cond, kind, slope, "ramp")
    with pytest.raises(ScenarioError, match="known presets"):
        preset_size("paper-5000")


def test_sweep_resumes_and_skips_finished_runs(tmp_path: Path, config: Config) -> None:
    rows = sweep("paper-500", tmp_path, config, backend="kinematic", workers=1, limit=3, progress=False)
    assert [r["skipped"] for r in rows] == [False] * 3
    first = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "runs").iterdir()}
    rows = sweep("paper-500", tmp_path, config, backend="kinematic", workers=2, limit=5, progress=False)
    assert sum(r["skipped"] for r in rows) == 3
    assert all((tmp_path / "runs" / n).stat().st_mtime_ns == t for n, t in first.items())
    cat = pl.read_parquet(tmp_path / "catalog.parquet")
    assert cat.height == 5
    assert set(cat.columns) >= {
        "run_id",
        "condition",
        "slope_kind",
        "slope_deg",
        "seed",
        "outcome",
        "dse_max",
        "min_clearance_m",
    }
    assert not list(tmp_path.glob("**/*.tmp"))
    table = summary(rows)
    assert table[-1]["condition"] == "all"


def test_a_killed_sweep_leaves_nothing_partial(tmp_path: Path) -> None:
    root = str(Path(__file__).resolve().parents[1])
    code = (
        f"import sys; sys.path.insert(0, {root!r})\n"
        "from sims.sweep import sweep\nfrom workbench.core.config import Config\n"
        f"sweep('paper-500', {str(tmp_path)!r}, Config(), backend='physics', workers=1, limit=50, progress=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        proc.wait(timeout=2.5)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    runs = list((tmp_path / "runs").glob("*.mcap")) if (tmp_path / "runs").exists() else []
    for p in runs:  # every file that exists is complete
        from workbench.core.doctor import doctor  # noqa: PLC0415

        assert doctor(p).ok, p
    rows = sweep("paper-500", tmp_path, Config(), backend="physics", workers=1, limit=len(runs) + 1, progress=False)
    assert sum(r["skipped"] for r in rows) == len(runs)


def test_sweep_cli_json(tmp_path: Path) -> None:
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench.cli",
            "sim",
            "sweep",
            "--preset",
            "field-2",
            "--campaign",
            str(tmp_path),
            "--workers",
            "1",
            "--json",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["runs"] == 1 and out["rows"][0]["condition"] == 14


def test_ray_executor_runs_the_same_tasks(tmp_path: Path, config: Config) -> None:
    ray = pytest.importorskip("ray", reason="the optional 'ray' extra is not installed")
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)  # a fresh local Ray
    try:
        rows = sweep(
            "paper-500",
            tmp_path / "ray",
            config,
            backend="kinematic",
            workers=2,
            limit=3,
            executor="ray",
            progress=False,
        )
        local = sweep("paper-500", tmp_path / "local", config, backend="kinematic", workers=1, limit=3, progress=False)
    finally:
        ray.shutdown()
    strip = [{k: v for k, v in r.items() if k not in ("path", "skipped")} for r in rows]
    assert strip == [{k: v for k, v in r.items() if k not in ("path", "skipped")} for r in local]
    for r in rows:
        assert Path(r["path"]).read_bytes() == (tmp_path / "local" / "runs" / Path(r["path"]).name).read_bytes()
