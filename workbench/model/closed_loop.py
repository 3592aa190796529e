"""Closed loop: a checkpoint drives the virtual prototype on seeds its data set never used, and the
expert drives the same seeds; outcomes side by side with Wilson 95% intervals.

Scenario ``i`` of a preset is re-randomised with seed ``seed_base + i`` (the data set's runs used
the preset's own seeds, ``i``); every planned run id is checked against the checkpoint's training,
validation and test runs before anything runs. A model trained on one slope class only meets that
class's scenarios.
"""

from __future__ import annotations

import json
import statistics
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from analysis.dataset import SLOPE_CLASSES
from sims.campaign import run, run_id
from sims.scenario import preset_scenario, preset_size
from workbench.core.config import Config
from workbench.core.executor import Executor, make_executor
from workbench.core.expert import ExpertController
from workbench.core.files import pack, unpack, write_text_atomic
from workbench.core.stats import wilson
from workbench.model.checkpoint import ModelError, load
from workbench.model.policy import LearnedController

DRIVERS = ("model", "expert")

# The 200 scenes every variant was ranked on so far (seeds 100,000 + i) are the selection set: the
# default. The test set is fresh seeds that nothing chose anything on: every scene of the preset,
# scored once per model (``test=True``); each use is recorded beside the checkpoint.
SELECTION_SEED_BASE = 100_000
TEST_SEED_BASE = {"paper-500": 500_000, "hard-300": 600_000}
TEST_LEDGER = "test-set.json"


def plan(ckpt: str | Path, preset: str, runs: int, seed_base: int, config: Config) -> list[dict[str, Any]]:
    ck = load(ckpt)
    kinds = SLOPE_CLASSES.get(str(ck.meta["slope_class"]), SLOPE_CLASSES["pooled"])
    used = set(ck.meta.get("train_runs", [])) | set(ck.meta.get("val_runs", [])) | set(ck.meta.get("test_runs", []))
    tasks: list[dict[str, Any]] = []
    size = preset_size(preset)
    # A preset of one scenario (the field presets) is re-randomised N times instead.
    for j in range(size if size > 1 else runs):
        if len(tasks) >= runs:
            break
        i = j if size > 1 else 0
        sc = preset_scenario(preset, i, config, seed=seed_base + j)
        if sc.slope_kind not in kinds:
            continue
        for backend in ("physics", "kinematic"):
            if run_id(sc, backend) in used:
                raise ModelError(
                    f"scenario {sc.name} seed {sc.seed} was in the model's data set; choose another --seed-base"
                )
        tasks.append({"index": i, "seed": sc.seed, "condition": sc.condition, "slope_kind": sc.slope_kind})
    if not tasks:
        raise ModelError(f"preset {preset} has no {ck.meta['slope_class']} scenarios for this model")
    return tasks


def _episode(task: dict[str, Any], ckpt_tar: bytes | None = None) -> dict[str, Any]:
    cfg: Config = task["config"]
    sc = preset_scenario(task["preset"], task["index"], cfg, seed=task["seed"])
    if task["driver"] == "expert":
        ctl: Any = ExpertController(cfg)
    else:
        ckpt = unpack(ckpt_tar) / "model.pt" if ckpt_tar is not None else task["ckpt"]
        ctl = LearnedController(ckpt, cfg)
    rec = run(sc, cfg, task["backend"], controller=ctl)
    return {
        "driver": task["driver"],
        "index": task["index"],
        "seed": task["seed"],
        "condition": sc.condition,
        "slope_kind": sc.slope_kind,
        "slope_deg": sc.slope_deg,
        "run_id": rec.run_id,
        "outcome": rec.outcome,
        **rec.metrics,
    }


def _ok(r: dict[str, Any]) -> bool:
    if r.get("_failed"):
        raise ModelError(f"a closed-loop episode failed: {r['error']}")
    return True


def _breakdown(rows: list[dict[str, Any]], key: str) -> dict[str, dict[str, int]]:
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        b = out.setdefault(str(r[key]), {"runs": 0, "successes": 0})
        b["runs"] += 1
        b["successes"] += r["outcome"] == "success"
    return dict(sorted(out.items(), key=lambda kv: (len(kv[0]), kv[0])))


@dataclass(frozen=True)
class DriverSummary:
    """One driver's outcomes over the scenes: successes with their Wilson 95% interval, failures
    by kind, clearance and DSE (``dse_margin``: max DSE / the critical value), per slope kind and
    condition."""

    runs: int
    successes: int
    success_rate: float
    wilson95: tuple[float, float]
    collisions: int
    rollovers: int
    outcomes: dict[str, int]
    min_clearance_m: dict[str, float] | None  # min, median
    dse_max: dict[str, float] | None  # max, median
    dse_margin: dict[str, float] | None  # max, median
    by_slope: dict[str, dict[str, int]]  # slope kind -> runs, successes
    by_condition: dict[str, dict[str, int]]

    def to_json(self) -> dict[str, Any]:
        return {**asdict(self), "wilson95": list(self.wilson95)}


def summarise(rows: list[dict[str, Any]], dse_critical: float = 7.26) -> DriverSummary:
    n = len(rows)
    k = sum(r["outcome"] == "success" for r in rows)
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    clear = [r["min_clearance_m"] for r in rows]
    dse = [r["dse_max"] for r in rows]
    return DriverSummary(
        runs=n,
        successes=k,
        success_rate=k / n if n else 0.0,
        wilson95=wilson(k, n),
        collisions=outcomes.get("collision", 0),
        rollovers=outcomes.get("rollover", 0),
        outcomes=outcomes,
        min_clearance_m={"min": min(clear), "median": statistics.median(clear)} if clear else None,
        dse_max={"max": max(dse), "median": statistics.median(dse)} if dse else None,
        dse_margin={"max": max(dse) / dse_critical, "median": statistics.median(dse) / dse_critical} if dse else None,
        by_slope=_breakdown(rows, "slope_kind"),
        by_condition=_breakdown(rows, "condition"),
    )


@dataclass(frozen=True)
class ClosedLoop:
    """A checkpoint (and the expert) on the scenes ``seed_base + i`` of a preset: each driver's
    summary, every episode's row, which scene set it was (selection, test or other) and, on the
    test set, which use of it this was."""

    checkpoint: str
    preset: str
    backend: str
    seed_base: int
    runs: int
    drivers: dict[str, DriverSummary]  # "model", "expert" (those that drove)
    episodes: list[dict[str, Any]]  # per episode and driver: scene, outcome and the run's metrics
    scenes: str  # selection | test | other
    test_set: dict[str, Any] | None = None  # {"use": N, "again": bool} on the test set
    model_above_critical_where_expert_below: int | None = None  # with both drivers

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "checkpoint": self.checkpoint,
            "preset": self.preset,
            "backend": self.backend,
            "seed_base": self.seed_base,
            "runs": self.runs,
            **{d: s.to_json() for d, s in self.drivers.items()},
            "episodes": self.episodes,
            "scenes": self.scenes,
        }
        if self.test_set is not None:
            out["test_set"] = self.test_set
        if self.model_above_critical_where_expert_below is not None:
            out["model_above_critical_where_expert_below"] = self.model_above_critical_where_expert_below
        return out


def evaluate(
    ckpt: str | Path,
    preset: str = "paper-500",
    runs: int | None = None,
    seed_base: int | None = None,
    backend: str = "physics",
    workers: int = 2,
    config: Config | None = None,
    progress: bool = True,
    drivers: tuple[str, ...] = DRIVERS,
    executor: str = "local",
    address: str | None = None,
    pool: Executor | None = None,
    test: bool = False,
    again: bool = False,
) -> ClosedLoop:
    """The model and the expert (``drivers``) on scenarios ``seed_base + i`` of ``preset``.
    ``pool``: an executor to reuse (DAgger's, whose workers are already up); else one is made
    from ``executor``, ``workers`` and ``address`` for this call. ``runs`` defaults to 100
    scenes from ``seed_base`` (default the selection set, ``SELECTION_SEED_BASE``). ``test``: the
    first ``runs`` scenes (default all) of the preset's test set (``TEST_SEED_BASE``, its own
    seeds), refused when the model met that test set before unless ``again``; the use is
    recorded beside the checkpoint and in the result."""
    cfg = config or Config()
    ledger: list[dict[str, Any]] = []
    if again and not test:
        raise ModelError(": only goes with the test set (a second look at it)", param="again")
    if test and seed_base is not None:
        raise ModelError(": the test set has its own seeds; leave it out", param="seed_base")
    if test:
        if preset not in TEST_SEED_BASE:
            raise ModelError(f"the test set has scenes of {', '.join(TEST_SEED_BASE)} only, not {preset}")
        seed_base = TEST_SEED_BASE[preset]
        runs = preset_size(preset) if runs is None else min(runs, preset_size(preset))
        ledger = test_uses(ckpt)
        before = [u for u in ledger if u["preset"] == preset]
        if before and not again:
            raise ModelError(
                f"this model was scored on the {preset} test set already ({before[-1]['date']}: "
                f"{before[-1]['successes']}/{before[-1]['runs']}); the test set is used once. Choose on the "
                "selection set (no test option); a second look needs the again option, and its result says so"
            )
    runs = 100 if runs is None else runs
    seed_base = SELECTION_SEED_BASE if seed_base is None else seed_base
    tasks = plan(ckpt, preset, runs, seed_base, cfg)
    path = str(load(ckpt).path)

    shared = pack(Path(path).parent, ("model.pt", "model.onnx")) if executor == "ray" else None
    jobs = [
        {**t, "driver": d, "ckpt": path, "preset": preset, "backend": backend, "config": cfg}
        for t in tasks
        for d in drivers
    ]
    rows = _drive(jobs, shared, pool, executor, workers, address, f"closed loop {preset}" if progress else None)
    by = {d: [r for r in rows if r["driver"] == d] for d in drivers}
    crit = cfg.stability.dse_critical
    scenes = "test" if test else ("selection" if seed_base == SELECTION_SEED_BASE else "other")
    summaries = {d: summarise(by[d], crit) for d in drivers}
    above = None
    if set(drivers) == set(DRIVERS):
        model = {(r["index"], r["seed"]): r for r in by["model"]}
        # runs the expert passes below the critical DSE in which the model goes above it
        above = sum(
            1 for e in by["expert"] if e["dse_max"] <= crit and model[(e["index"], e["seed"])]["dse_max"] > crit
        )
    res = ClosedLoop(path, preset, backend, seed_base, len(tasks), summaries, rows, scenes, None, above)
    if test:
        res = replace(res, test_set=_record_use(Path(path).parent, ledger, res, again))
    return res


def _drive(
    jobs: list[dict[str, Any]],
    shared: bytes | None,
    pool: Executor | None,
    executor: str,
    workers: int,
    address: str | None,
    label: str | None,
) -> list[dict[str, Any]]:
    """Every episode of ``jobs`` on ``pool`` (or an executor made for them), in scene order."""
    rows: list[dict[str, Any]] = []
    ex = pool or make_executor(executor, workers, address)
    try:
        it = (r for r in ex.map_unordered(_episode, jobs, shared) if _ok(r))
        if label is not None:
            from tqdm import tqdm  # noqa: PLC0415

            it = tqdm(it, total=len(jobs), desc=label, unit="run", leave=False)
        rows.extend(it)
    finally:
        if pool is None:
            ex.close()
    return sorted(rows, key=lambda r: (r["index"], r["seed"], r["driver"]))


def _record_use(folder: Path, ledger: list[dict[str, Any]], res: ClosedLoop, again: bool) -> dict[str, Any]:
    """The test set's use, added to the model's ledger (test-set.json beside the checkpoint)."""
    ledger.append(
        {
            "preset": res.preset,
            "seed_base": res.seed_base,
            "runs": res.runs,
            "successes": res.drivers["model"].successes if "model" in res.drivers else None,
            "date": time.strftime("%Y-%m-%d", time.gmtime()),
            "again": again,
        }
    )
    write_text_atomic(folder / TEST_LEDGER, json.dumps(ledger, indent=1) + "\n")
    return {"use": sum(u["preset"] == res.preset for u in ledger), "again": again}


def test_uses(ckpt: str | Path) -> list[dict[str, Any]]:
    """Every time the model at ``ckpt`` was scored on a test set (its folder's ledger)."""
    p = Path(str(load(ckpt).path)).parent / TEST_LEDGER
    if not p.is_file():
        return []
    try:
        uses = json.loads(p.read_text())
    except json.JSONDecodeError as err:
        raise ModelError(f"{p}: not a test-set ledger ({err}); restore it from the model's copy") from None
    if not isinstance(uses, list):
        raise ModelError(f"{p}: not a test-set ledger (a list of uses)")
    return uses


def markdown(result: ClosedLoop) -> str:
    def cell(v: dict[str, float] | None, sub: str) -> str:
        return f"{v[sub]:.3f}" if v else "-"

    drivers = [d for d in DRIVERS if d in result.drivers]
    lines = [
        "| driver | success | Wilson 95% | collisions | rollovers | other failures | min clearance min / median (m) | DSE margin max / median (DSE / 7.26) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for d in drivers:
        s = result.drivers[d]
        other = s.runs - s.successes - s.collisions - s.rollovers
        lines.append(
            f"| {d} | {s.successes}/{s.runs} ({100 * s.success_rate:.1f}%) | "
            f"{100 * s.wilson95[0]:.1f}-{100 * s.wilson95[1]:.1f}% | {s.collisions} | {s.rollovers} | "
            f"{other} | {cell(s.min_clearance_m, 'min')} / {cell(s.min_clearance_m, 'median')} | "
            f"{cell(s.dse_margin, 'max')} / {cell(s.dse_margin, 'median')} |"
        )
    for key, title in (("by_slope", "slope kind"), ("by_condition", "condition")):
        per = {d: getattr(result.drivers[d], key) for d in drivers}
        groups = sorted({g for d in drivers for g in per[d]}, key=lambda g: (len(g), g))
        lines += ["", f"| {title} | " + " | ".join(drivers) + " |", "|---|" + "---|" * len(drivers)]
        for g in groups:
            cells = []
            for d in drivers:
                b = per[d].get(g)
                cells.append(f"{b['successes']}/{b['runs']}" if b else "-")
            lines.append(f"| {g} | " + " | ".join(cells) + " |")
    if result.model_above_critical_where_expert_below is not None:
        lines += [
            "",
            f"Runs the expert passes below the critical DSE and the model drives above it: "
            f"{result.model_above_critical_where_expert_below}.",
        ]
    return "\n".join(lines)
