"""Closed loop: a checkpoint drives the virtual prototype on seeds its data set never used, and the
expert drives the same seeds; outcomes side by side with Wilson 95% intervals.

Scenario ``i`` of a preset is re-randomised with seed ``seed_base + i`` (the data set's runs used
the preset's own seeds, ``i``); every planned run id is checked against the checkpoint's training,
validation and test runs before anything runs. A model trained on one slope class only meets that
class's scenarios.
"""

from __future__ import annotations

import math
import statistics
from pathlib import Path
from typing import Any

from analysis.dataset import SLOPE_CLASSES
from sims.campaign import run, run_id
from sims.scenario import preset_scenario, preset_size
from workbench.core.config import Config
from workbench.core.executor import make_executor
from workbench.core.expert import ExpertController
from workbench.model.checkpoint import ModelError, load
from workbench.model.policy import LearnedController

DRIVERS = ("model", "expert")


def wilson(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n``."""
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / d
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, mid - half), min(1.0, mid + half))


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


def _episode(task: dict[str, Any]) -> dict[str, Any]:
    cfg: Config = task["config"]
    sc = preset_scenario(task["preset"], task["index"], cfg, seed=task["seed"])
    ctl = ExpertController(cfg) if task["driver"] == "expert" else LearnedController(task["ckpt"], cfg)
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


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    n = len(rows)
    k = sum(r["outcome"] == "success" for r in rows)
    lo, hi = wilson(k, n)
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    clear = [r["min_clearance_m"] for r in rows]
    dse = [r["dse_max"] for r in rows]
    return {
        "runs": n,
        "successes": k,
        "success_rate": k / n if n else 0.0,
        "wilson95": [lo, hi],
        "collisions": outcomes.get("collision", 0),
        "rollovers": outcomes.get("rollover", 0),
        "outcomes": outcomes,
        "min_clearance_m": {"min": min(clear), "median": statistics.median(clear)} if clear else None,
        "dse_max": {"max": max(dse), "median": statistics.median(dse)} if dse else None,
    }


def evaluate(
    ckpt: str | Path,
    preset: str = "paper-500",
    runs: int = 100,
    seed_base: int = 100_000,
    backend: str = "physics",
    workers: int = 2,
    config: Config | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    cfg = config or Config()
    tasks = plan(ckpt, preset, runs, seed_base, cfg)
    path = str(load(ckpt).path)
    jobs = [
        {**t, "driver": d, "ckpt": path, "preset": preset, "backend": backend, "config": cfg}
        for t in tasks
        for d in DRIVERS
    ]
    rows: list[dict[str, Any]] = []
    it = make_executor("local", workers).map_unordered(_episode, jobs)
    if progress:
        from tqdm import tqdm  # noqa: PLC0415

        it = tqdm(it, total=len(jobs), desc=f"closed loop {preset}", unit="run", leave=False)
    rows.extend(it)
    rows.sort(key=lambda r: (r["index"], r["seed"], r["driver"]))
    by = {d: [r for r in rows if r["driver"] == d] for d in DRIVERS}
    return {
        "checkpoint": path,
        "preset": preset,
        "backend": backend,
        "seed_base": seed_base,
        "runs": len(tasks),
        "model": summarise(by["model"]),
        "expert": summarise(by["expert"]),
        "episodes": rows,
    }


def markdown(result: dict[str, Any]) -> str:
    def cell(s: dict[str, Any], key: str, sub: str) -> str:
        return f"{s[key][sub]:.3f}" if s[key] else "-"

    lines = [
        "| driver | success | Wilson 95% | collisions | rollovers | other failures | min clearance min / median (m) | DSE max max / median |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for d in DRIVERS:
        s = result[d]
        other = s["runs"] - s["successes"] - s["collisions"] - s["rollovers"]
        lines.append(
            f"| {d} | {s['successes']}/{s['runs']} ({100 * s['success_rate']:.1f}%) | "
            f"{100 * s['wilson95'][0]:.1f}-{100 * s['wilson95'][1]:.1f}% | {s['collisions']} | {s['rollovers']} | "
            f"{other} | {cell(s, 'min_clearance_m', 'min')} / {cell(s, 'min_clearance_m', 'median')} | "
            f"{cell(s, 'dse_max', 'max')} / {cell(s, 'dse_max', 'median')} |"
        )
    return "\n".join(lines)
