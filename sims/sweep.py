"""Sweeps: many runs of a preset as idempotent tasks on one executor interface (process pool or Ray).

Each task writes ``DIR/runs/<run_id>.mcap`` atomically (the writer renames on success), so a killed
sweep resumes where it stopped and leaves nothing partial. A task whose file exists is finished
only if the file matches the digest the catalogue recorded, or passes ``doctor``; otherwise it is
redone and its row says why.
The catalogue (``DIR/catalog.parquet``) is rebuilt from the runs' own metadata at the end.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from sims.campaign import row_from_file, run_id, simulate, write_catalog
from sims.scenario import preset_scenario, preset_size
from workbench.core.catalog import recorded_digests
from workbench.core.config import Config
from workbench.core.doctor import check_run
from workbench.core.errors import ScenarioError
from workbench.core.executor import make_executor
from workbench.core.files import sha256_of


@dataclass(frozen=True)
class Task:
    preset: str
    index: int
    backend: str
    campaign: str
    config: Config
    digest: str | None = None  # sha256 of the run's file as the catalogue recorded it

    @property
    def path(self) -> Path:
        sc = preset_scenario(self.preset, self.index, self.config)
        return Path(self.campaign) / "runs" / f"{run_id(sc, self.backend)}.mcap"


def run_task(task: Task) -> dict[str, Any]:
    """Run one task unless a sound file of it exists; either way return its catalogue row.

    An existing file counts as finished only if it matches the digest recorded when it was
    written, or passes ``doctor``; otherwise the run is redone and the row says why."""
    path = task.path
    redone = None
    if path.exists():
        sound = task.digest is not None and sha256_of(path) == task.digest
        reason = None if sound else check_run(path)
        row = row_from_file(path) if reason is None else None
        if row is not None:
            return {**row, "mcap_sha256": sha256_of(path), "skipped": True}
        redone = reason or "the file holds no run metadata"
    sc = preset_scenario(task.preset, task.index, task.config)
    row = simulate(sc, path, task.config, task.backend)
    return {**row, "skipped": False, **({"redone": redone} if redone else {})}


def sweep(
    preset: str,
    campaign: str | Path,
    config: Config,
    *,
    backend: str = "physics",
    workers: int = 1,
    limit: int | None = None,
    executor: str = "local",
    address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """Run (or resume) a preset into ``campaign``; returns one row per run, sorted by run id."""
    n = preset_size(preset)
    if limit is not None:
        if limit < 1:
            raise ScenarioError(f"--limit must be at least 1, got {limit}")
        n = min(n, limit)
    root = Path(campaign)
    (root / "runs").mkdir(parents=True, exist_ok=True)
    digests = recorded_digests(root)
    tasks = [Task(preset, i, backend, str(root), config) for i in range(n)]
    tasks = [replace(t, digest=digests.get(t.path.stem)) for t in tasks]
    ex = make_executor(executor, workers, address)
    rows: list[dict[str, Any]] = []
    bar = tqdm(
        total=len(tasks), desc=f"{preset} ({backend})", unit="run", file=sys.stderr, disable=None if progress else True
    )
    try:
        for row in ex.map_unordered(run_task, tasks):
            rows.append(row)
            bar.update(1)
            bar.set_postfix(ok=sum(r["outcome"] == "success" for r in rows))
    finally:
        bar.close()
    rows.sort(key=lambda r: r["run_id"])
    write_catalog([{k: v for k, v in r.items() if k not in ("skipped", "redone")} for r in rows], root)
    return rows


def summary(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Success counts by condition (rows) and slope kind (columns), with totals."""
    kinds = ("flat", "uphill", "downhill", "cross")
    out = []
    for cond in sorted({int(r["condition"]) for r in rows}):
        line: dict[str, Any] = {"condition": cond}
        for k in kinds:
            sel = [r for r in rows if int(r["condition"]) == cond and r["slope_kind"] == k]
            line[k] = f"{sum(r['outcome'] == 'success' for r in sel)}/{len(sel)}" if sel else "-"
        sel = [r for r in rows if int(r["condition"]) == cond]
        line["all"] = f"{sum(r['outcome'] == 'success' for r in sel)}/{len(sel)}"
        out.append(line)
    total: dict[str, Any] = {"condition": "all"}
    for k in kinds:
        sel = [r for r in rows if r["slope_kind"] == k]
        total[k] = f"{sum(r['outcome'] == 'success' for r in sel)}/{len(sel)}" if sel else "-"
    total["all"] = f"{sum(r['outcome'] == 'success' for r in rows)}/{len(rows)}"
    out.append(total)
    return out
