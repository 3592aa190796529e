"""Choose a model's settings on the validation runs: every combination of a grid, one fit each.

The test runs are not looked at: each trial's test metrics are dropped before anything is
written, so a tuned Table V (``evaluate table-v --set MODEL:...``) still scores on runs no
choice has seen. The trial with the lowest validation ARE wins (the paper's metric; the
validation loss, which early stopping follows, is listed beside it).
"""

from __future__ import annotations

import itertools
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from workbench.core.files import write_text_atomic
from workbench.model.fits import run_fits, split_overrides
from workbench.model.registry import SPECS, ModelError
from workbench.model.train import TrainOptions, models_dir


def parse_grid(items: list[str]) -> dict[str, list[str]]:
    """``["hidden=32,64", "lr=0.001,0.005"]`` -> ``{"hidden": ["32", "64"], "lr": [...]}``."""
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        vals = [v.strip() for v in values.split(",") if v.strip()]
        if not sep or not key.strip() or not vals:
            raise ModelError(f" {item!r}: write KEY=V1,V2,... (say hidden=32,64,128)", param="grid")
        if key.strip() in grid:
            raise ModelError(f" {key.strip()} is given twice; list all its values in one --grid", param="grid")
        grid[key.strip()] = vals
    return grid


@dataclass(frozen=True)
class Trial:
    """One combination of the grid, fitted once, scored on the validation runs."""

    trial: int
    settings: dict[str, str]
    val_are_pct: float
    val_loss: float
    epochs_run: int
    train_seconds: float
    folder: str


@dataclass(frozen=True)
class Tuned:
    """A tuning: every trial, the winner (lowest validation ARE) and its ``--set`` value.
    ``to_json()`` is ``tune.json`` with the folder it lies in."""

    dataset: str
    model: str
    slope_class: str
    seed: int
    grid: dict[str, list[str]]
    options: dict[str, Any]  # the common training options (TrainOptions without init, arch)
    trials: tuple[Trial, ...]
    best: Trial
    set: str
    wall_s: float
    folder: str
    note: str = "chosen on validation runs only; test metrics of the trials are not kept"

    def to_json(self) -> dict[str, Any]:
        out = {k: getattr(self, k) for k in ("dataset", "model", "slope_class", "seed", "grid", "options")}
        return {
            **out,
            "trials": [asdict(t) for t in self.trials],
            "best": asdict(self.best),
            "set": self.set,
            "wall_s": self.wall_s,
            "note": self.note,
            "folder": self.folder,
        }


def tune(
    dataset: str | Path,
    model: str,
    grid: dict[str, list[str]],
    opts: TrainOptions | None = None,
    workers: int = 2,
    out: str | Path | None = None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
) -> Tuned:
    """Fit ``model`` once per combination of ``grid`` (on the executor); write ``tune.json`` and
    ``tune.md`` to ``out``; the trials' own metrics.json lose their test scores."""
    if model not in SPECS or SPECS[model].fit != "gradient":
        raise ModelError(f"tune {model!r}: only the networks have settings to tune")
    if not grid:
        raise ModelError("give at least one --grid KEY=V1,V2,...")
    base = opts or TrainOptions()
    folder = Path(dataset)
    keys = list(grid)
    trials = [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(grid[k] for k in keys))]
    root = Path(out) if out else models_dir(folder) / f"tune-{folder.name}-{base.slope_class}-{model}"
    tasks: list[dict[str, Any]] = [
        {
            "dataset": str(folder),
            "model": model,
            "opts": split_overrides(model, t, base),  # bad keys or values fail before any fit
            "out": str(root / f"trial-{i:02d}"),
        }
        for i, t in enumerate(trials)
    ]
    t0 = time.perf_counter()
    done = run_fits(folder, tasks, workers, executor, address, f"tune {model}" if progress else None)
    rows = tuple(
        Trial(i, settings, r.val["are_pct"], r.val["loss"], r.epochs_run, r.train_seconds, task["out"])
        for i, (settings, task, r) in enumerate(zip(trials, tasks, done, strict=True))
    )
    best = min(rows, key=lambda r: r.val_are_pct)
    result = Tuned(
        dataset=str(folder),
        model=model,
        slope_class=base.slope_class,
        seed=base.seed,
        grid=grid,
        options={k: v for k, v in base.__dict__.items() if k not in ("init", "arch")},
        trials=rows,
        best=best,
        set=f"{model}:" + ",".join(f"{k}={v}" for k, v in best.settings.items()),
        wall_s=round(time.perf_counter() - t0, 1),
        folder=str(root),
    )
    write_text_atomic(
        root / "tune.json", json.dumps({k: v for k, v in result.to_json().items() if k != "folder"}, indent=1)
    )
    write_text_atomic(root / "tune.md", markdown(result))
    for r in rows:  # the trials' own metrics.json hold test scores: strip them, nothing may peek
        mj = Path(r.folder) / "metrics.json"
        if mj.is_file():
            m = json.loads(mj.read_text())
            for k in ("test", "test_are_per_run", "test_slope_per_run"):
                m.pop(k, None)
            write_text_atomic(mj, json.dumps(m, indent=1))
    return result


def markdown(result: Tuned) -> str:
    keys = list(result.grid)
    lines = [
        f"# Tuning {SPECS[result.model].label} on {result.dataset} ({result.slope_class}, seed {result.seed})",
        "",
        "Chosen by validation ARE; the test runs were not used.",
        "",
        "| " + " | ".join([*keys, "val ARE %", "val loss", "epochs", "train s"]) + " |",
        "|" + "---|" * (len(keys) + 4),
    ]
    for r in sorted(result.trials, key=lambda r: r.val_are_pct):
        mark = " **(chosen)**" if r.trial == result.best.trial else ""
        cells = [str(r.settings[k]) for k in keys]
        cells += [f"{r.val_are_pct:.2f}{mark}", f"{r.val_loss:.4f}", str(r.epochs_run)]
        cells.append(f"{r.train_seconds:.0f}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"Use it: `workbench evaluate table-v ... --set {result.set}`", ""]
    return "\n".join(lines)
