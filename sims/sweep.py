"""Sweeps: many runs of a preset as tasks on one executor interface (process pool or Ray).

A task runs its scenario on the worker and returns the run's MCAP bytes with its catalogue row;
the driver writes ``DIR/runs/<run_id>.mcap`` atomically after checking the bytes against the
digest the worker computed, so workers need no shared disk and a killed sweep (or a lost worker)
leaves nothing partial. Before anything runs, the driver skips the runs whose file exists and is
sound (it matches the digest the catalogue recorded, or passes ``doctor``); a file that is not
sound is redone and its row says why. A task that still fails after the executor's retries is
reported with its reason and left out of the catalogue.

A campaign may also be a URI that every node reaches (``workbench.core.store``: a shared mount
as ``file://``, ``s3://``, ``gs://``): then each worker writes its run into ``URI/runs/``
itself (atomically, read back and checked) and sends only its row, and the driver keeps the
catalogue, so no run crosses the driver's link.
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

import workbench
from sims.campaign import row_from_file, run_id, simulate, write_catalog
from sims.scenario import preset_scenario, preset_size
from workbench.core.catalog import CATALOG, ROWS, Flushes, recorded_digests
from workbench.core.config import Config
from workbench.core.doctor import check_run
from workbench.core.errors import ScenarioError
from workbench.core.executor import make_executor
from workbench.core.files import sha256_of, sha256_of_bytes, write_bytes_atomic
from workbench.core.store import Store, is_uri


@dataclass(frozen=True)
class Task:
    preset: str
    index: int
    backend: str
    campaign: str
    config: Config
    digest: str | None = None  # sha256 of the run's file as the catalogue recorded it

    @property
    def name(self) -> str:
        """The run's name inside the campaign: ``runs/<run_id>.mcap``."""
        sc = preset_scenario(self.preset, self.index, self.config)
        return f"runs/{run_id(sc, self.backend)}.mcap"

    @property
    def run_id(self) -> str:
        return self.name[len("runs/") : -len(".mcap")]

    @property
    def path(self) -> Path:
        """The run's file in a local campaign."""
        return Path(self.campaign) / self.name

    @property
    def location(self) -> str:
        """Where the run lives: a local path, or the URL in a URI campaign."""
        return f"{self.campaign.rstrip('/')}/{self.name}" if is_uri(self.campaign) else str(self.path)


def finished(task: Task, store: Store | None = None) -> tuple[dict[str, Any] | None, str | None]:
    """The row of a task whose file exists and is sound, else (None, why it must be redone);
    ``store``: the task's URI campaign, opened once by the caller."""
    if store is not None:
        if not store.exists(task.name):
            return None, None
        with tempfile.TemporaryDirectory() as d:  # the local checks, on a private copy
            local = Path(d) / Path(task.name).name
            local.write_bytes(store.read(task.name))
            row, why = _finished_file(local, task.digest)
        return ({**row, "path": task.location} if row else None), why
    if not task.path.exists():
        return None, None
    return _finished_file(task.path, task.digest)


def _finished_file(path: Path, digest: str | None) -> tuple[dict[str, Any] | None, str | None]:
    sound = digest is not None and sha256_of(path) == digest
    reason = None if sound else check_run(path)
    row = row_from_file(path) if reason is None else None
    if row is not None:
        return {**row, "mcap_sha256": sha256_of(path), "skipped": True}, None
    return None, reason or "the file holds no run metadata"


def simulate_task(task: Task) -> dict[str, Any]:
    """On a worker: run the scenario into a private temporary file; return its row and bytes."""
    sc = preset_scenario(task.preset, task.index, task.config)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / Path(task.name).name
        row = simulate(sc, path, task.config, task.backend)
        data = path.read_bytes()
    # where the worker ran: which code, and whether it could see the driver's campaign at all
    seen = {"code": str(Path(workbench.__file__).resolve().parent), "saw_campaign": Path(task.campaign).exists()}
    if is_uri(task.campaign):  # the worker writes the run itself; only the row travels
        url = Store(task.campaign).put(task.name, data)
        return {**row, "path": url, "_size": len(data), "_index": task.index, "_worker": seen}
    return {**row, "mcap": data, "_index": task.index, "_worker": seen}


@dataclass(frozen=True)
class SweepResult:
    """What a sweep did: the runs of the catalogue (done now or before), the tasks that failed
    after the executor's retries (left out of the catalogue), and where the workers ran."""

    preset: str
    campaign: str
    runs: list[dict[str, Any]]  # catalogue rows, sorted by run id; "skipped" / "redone" say how each came
    failed: list[dict[str, Any]]  # run_id, outcome "failed", error
    workers_seen: list[dict[str, Any]] = field(default_factory=list)

    @property
    def skipped(self) -> int:
        return sum(bool(r.get("skipped")) for r in self.runs)

    @property
    def success(self) -> int:
        return sum(r["outcome"] == "success" for r in self.runs)

    @property
    def not_successful(self) -> list[dict[str, Any]]:
        return [r for r in self.runs if r["outcome"] != "success"]

    @property
    def rows(self) -> list[dict[str, Any]]:
        """Every run and every failed task."""
        return self.runs + self.failed

    @property
    def catalogue(self) -> str:
        """Where the catalogue lies: a local campaign's file, a URI campaign's row objects."""
        return f"{self.campaign.rstrip('/')}/{ROWS}/" if is_uri(self.campaign) else str(Path(self.campaign) / CATALOG)

    def to_json(self) -> dict[str, Any]:
        return {
            "campaign": self.campaign,
            "runs": len(self.runs),
            "skipped": self.skipped,
            "success": self.success,
            "rows": self.runs,
            "failed_tasks": self.failed,
        }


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
) -> SweepResult:
    """Run (or resume) a preset into ``campaign``: every run of the catalogue, and the tasks that failed."""
    n = preset_size(preset)
    if workers < 1:
        raise ScenarioError(f"workers must be at least 1, got {workers}")
    if limit is not None:
        if limit < 1:
            raise ScenarioError(f"limit must be at least 1, got {limit}")
        n = min(n, limit)
    store = Store(str(campaign)) if is_uri(campaign) else None
    root: str | Path = store.uri if store else Path(campaign)
    if store is None:
        (Path(root) / "runs").mkdir(parents=True, exist_ok=True)
    digests = recorded_digests(root)
    tasks = [Task(preset, i, backend, str(root), config) for i in range(n)]
    tasks = [replace(t, digest=digests.get(t.run_id)) for t in tasks]
    rows: list[dict[str, Any]] = []
    todo: list[Task] = []
    redo: dict[int, str] = {}
    for t in tasks:
        row, why = finished(t, store)
        if row is not None:
            rows.append(row)
        else:
            todo.append(t)
            if why:
                redo[t.index] = why
    by_index = {t.index: t for t in todo}
    ex = make_executor(executor, workers, address) if todo else None
    failures: list[dict[str, Any]] = []
    workers_seen: list[dict[str, Any]] = []
    bar = tqdm(
        total=len(tasks), desc=f"{preset} ({backend})", unit="run", file=sys.stderr, disable=None if progress else True
    )
    bar.update(len(rows))
    flushes = Flushes()
    try:
        for res in ex.map_unordered(simulate_task, todo) if ex is not None else []:
            t = by_index[res["_index"]]
            if res.get("_failed"):
                failures.append({"run_id": t.run_id, "outcome": "failed", "error": res["error"], "skipped": False})
                continue
            if store is not None:  # the worker wrote it and read it back; the driver checks it is there
                why = None if store.size(t.name) == res["_size"] else "the run the worker wrote is not in the campaign"
            else:
                data = res.pop("mcap")
                why = None if sha256_of_bytes(data) == res["mcap_sha256"] else "the run's bytes arrived damaged"
                if why is None:
                    write_bytes_atomic(t.path, data)
            if why is not None:
                failures.append({"run_id": t.run_id, "outcome": "failed", "error": why, "skipped": False})
                continue
            row = {k: v for k, v in res.items() if not k.startswith("_")}
            workers_seen.append(res.get("_worker", {}))
            rows.append(
                {**row, "path": t.location, "skipped": False, **({"redone": redo[t.index]} if t.index in redo else {})}
            )
            bar.update(1)
            bar.set_postfix(ok=sum(r["outcome"] == "success" for r in rows))
            if flushes.due(len(rows)):
                _write_rows(rows[flushes.done :], root)  # a driver killed later resumes from digests, not doctor
                flushes.wrote(len(rows))
    finally:
        bar.close()
        if ex is not None:
            ex.close()
        _write_rows(rows[flushes.done :], root)  # also when interrupted: the runs done are in the catalogue
    rows.sort(key=lambda r: r["run_id"])
    return SweepResult(preset, str(root), rows, failures, workers_seen)


def _write_rows(rows: list[dict[str, Any]], root: str | Path) -> None:
    write_catalog([{k: v for k, v in r.items() if k not in ("skipped", "redone")} for r in rows], root)


def success_table(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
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
