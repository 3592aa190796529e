"""Simulated runs as campaign entries: run one scenario to an MCAP, and keep the campaign catalogue."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import polars as pl

from ingest.simrun import write_sim_run
from sims.kinematic import run_kinematic
from sims.scenario import Scenario, encounter
from workbench.core.config import Config
from workbench.core.errors import ScenarioError

BACKENDS = ("kinematic",)
CATALOG = "catalog.parquet"


def run_id(scenario: Scenario) -> str:
    """A run id that names the scenario and seed (stable: the same request gives the same id)."""
    return f"{scenario.backend}-c{scenario.condition:02d}-{scenario.slope_kind}{scenario.slope_deg:g}-s{scenario.seed}"


def simulate(scenario: Scenario, out: str | Path, config: Config, backend: str = "kinematic") -> dict[str, Any]:
    """Run ``scenario`` on ``backend`` and write its contract MCAP to ``out``; returns its catalogue row."""
    if backend not in BACKENDS:
        raise ScenarioError(f"unknown backend {backend!r}; available now: {', '.join(BACKENDS)}")
    rec = run_kinematic(scenario, config)
    rec.run_id = run_id(scenario)
    path = write_sim_run(rec, out, config)
    return {
        "run_id": rec.run_id,
        "source": "sim",
        "backend": backend,
        "scenario": scenario.name,
        "condition": scenario.condition,
        "slope_kind": scenario.slope_kind,
        "slope_deg": scenario.slope_deg,
        "seed": scenario.seed,
        "outcome": rec.outcome,
        **rec.metrics,
        "path": str(path),
    }


def simulate_encounter(
    condition: int,
    slope_kind: str,
    slope_deg: float,
    seed: int,
    out: str | Path,
    config: Config,
    backend: str = "kinematic",
) -> dict[str, Any]:
    return simulate(encounter(condition, slope_kind, slope_deg, seed, config), out, config, backend)


def write_catalog(rows: list[dict[str, Any]], campaign: str | Path) -> Path:
    """Write (or replace) ``campaign/catalog.parquet`` atomically, one row per run."""
    path = Path(campaign) / CATALOG
    tmp = path.with_name(f".{CATALOG}.{os.getpid()}.tmp")
    try:
        pl.DataFrame(rows).write_parquet(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
