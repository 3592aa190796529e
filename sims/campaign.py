"""Simulated runs as campaign entries: run one scenario to an MCAP, and keep the campaign catalogue."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ingest.simrun import SimRecord, write_sim_run
from sims.record import check_rates
from sims.scenario import Scenario, encounter, terrain_for
from workbench.core import catalog
from workbench.core.config import Config
from workbench.core.controller import Controller
from workbench.core.errors import ScenarioError
from workbench.core.files import sha256_of
from workbench.core.logfile import LogReader

BACKENDS = ("physics", "kinematic")
CATALOG_COLUMNS = (
    "run_id",
    "source",
    "backend",
    "scenario",
    "condition",
    "slope_kind",
    "slope_deg",
    "ground",
    "roughness",
    "seed",
    "outcome",
    "min_clearance_m",
    "dse_max",
    "dse_max_logged",
    "dse_max_online",
    "time_s",
    "path_length_m",
    "path",
    "mcap_sha256",
)


def run_id(scenario: Scenario, backend: str) -> str:
    """A run id that names the scenario, seed and backend (the same request gives the same id)."""
    name = scenario.name if scenario.name.endswith(f"-s{scenario.seed}") else f"{scenario.name}-s{scenario.seed}"
    return f"{name}-{backend}"


def run(
    scenario: Scenario, config: Config, backend: str = "physics", controller: Controller | None = None
) -> SimRecord:
    """Run ``scenario`` closed-loop on ``backend`` (the expert drives unless a controller is given)."""
    check_rates(config)
    if backend == "physics" and config.drive.kind != "tracked":
        raise ScenarioError(
            f"the physics backend models tracked vehicles on soil; {config.drive.vehicle} is a {config.drive.kind} "
            "drive: use --backend kinematic"
        )
    if backend == "physics":
        from sims.physics import run_physics  # noqa: PLC0415 - pybullet only when it is used

        rec = run_physics(scenario, terrain_for(scenario), config, controller)
    elif backend == "kinematic":
        from sims.kinematic import run_kinematic  # noqa: PLC0415

        rec = run_kinematic(scenario, config, controller)
    else:
        raise ScenarioError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}")
    rec.run_id = run_id(scenario, backend)
    rec.scenario = {**rec.scenario, "backend": backend}
    return rec


def catalog_row(rec: SimRecord, path: Path) -> dict[str, Any]:
    return _row(rec.run_id, rec.scenario, rec.outcome, rec.metrics, path)


def _row(run_id: str, sc: dict[str, Any], outcome: str, metrics: dict[str, Any], path: Path) -> dict[str, Any]:
    """A run's catalogue row from its scenario's fields (the record's, or its file's ``run``
    metadata), its outcome and metrics."""
    return {
        "run_id": run_id,
        "source": "sim",
        "backend": sc.get("backend", ""),
        "scenario": sc["name"],
        "condition": int(sc["condition"]),
        "slope_kind": sc["slope_kind"],
        "slope_deg": float(sc["slope_deg"]),
        "ground": sc.get("ground", "plane"),
        "roughness": sc.get("roughness", ""),
        "seed": int(sc["seed"]),
        "outcome": outcome,
        **metrics,
        "path": str(path),
    }


def simulate(scenario: Scenario, out: str | Path, config: Config, backend: str = "physics") -> dict[str, Any]:
    """Run ``scenario`` and write its contract MCAP to ``out``; returns its catalogue row (with
    the file's sha256, so that a resumed sweep can trust it without re-checking it)."""
    rec = run(scenario, config, backend)
    path = write_sim_run(rec, out, config)
    return {**catalog_row(rec, path), "mcap_sha256": sha256_of(path)}


def simulate_encounter(
    condition: int,
    slope_kind: str,
    slope_deg: float,
    seed: int,
    out: str | Path,
    config: Config,
    backend: str = "physics",
) -> dict[str, Any]:
    return simulate(encounter(condition, slope_kind, slope_deg, seed, config), out, config, backend)


def row_from_file(path: Path) -> dict[str, Any] | None:
    """The catalogue row of a finished run, rebuilt from its MCAP's ``run`` metadata."""
    try:
        with LogReader(path, validate_crcs=False) as r:
            meta = r.metadata().get("run")
    except Exception:  # an unreadable file is simply not finished
        return None
    if not meta:
        return None
    metrics = json.loads(meta.get("metrics", "{}"))
    return _row(meta["run_id"], {**meta, "name": meta["scenario"]}, meta["outcome"], metrics, path)


def write_catalog(rows: list[dict[str, Any]], campaign: str | Path) -> Path | str:
    """Add ``rows`` to ``campaign/catalog.parquet`` (rows of the same run id are replaced), atomically."""
    return catalog.merge(campaign, rows)
