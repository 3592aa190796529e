"""Table V: every model on the same splits and seeds, per slope class, with the paper beside it.

For each slope class (the paper trains one network for uphill/downhill runs and one for
longitudinal-slope runs) every model is trained with seeds 0..N-1 and scored on the held-out test
runs: ARE (%) and loss as the paper defines them, MAE and RMSE (rad/s); mean and a Student-t 95%
interval over seeds. "all" scores each test run with its own class's model (windows pooled), the
figure comparable with the paper's single column. Figures: ARE against slope angle (Fig. 11) and
violins of per-run ARE (Fig. 12).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from analysis.dataset import read_info
from analysis.frames import AnalysisError
from workbench.core.files import write_text_atomic
from workbench.core.plots import pyplot, save_figure
from workbench.core.stats import t95
from workbench.model.fits import run_fits, split_overrides
from workbench.model.registry import NETWORKS, SPECS, ModelError
from workbench.model.train import Trained, TrainOptions, models_dir
from workbench.model.tune import tune

PAPER = {  # Table V of the paper: ARE (%), loss
    "gru": (21.77, 0.053),
    "lstm": (22.09, 0.091),
    "lstm_cnn": (18.97, 0.032),
    "rnn": (28.12, 0.179),
    "bp": (34.11, 0.237),
    "attention_lstm": (14.95, 0.027),
}
METRICS = ("are_pct", "loss", "mae", "rmse")
CLASSES = ("updown", "cross")
SLOW_FIRST = ("attention_lstm", "lstm_cnn", "gru", "lstm", "rnn", "bp")


def interval(values: list[float]) -> dict[str, Any]:
    """Mean and Student-t 95% interval (the interval collapses to the mean for one seed)."""
    v = np.asarray(values, dtype=np.float64)
    mean = float(v.mean())
    if v.size < 2:
        return {"mean": mean, "ci95": [mean, mean], "values": v.tolist()}
    half = t95(v.size - 1) * float(v.std(ddof=1)) / math.sqrt(v.size)
    return {"mean": mean, "ci95": [mean - half, mean + half], "values": v.tolist()}


@dataclass(frozen=True)
class TableV:
    """Table V as run: per slope class (and "all") and model, each metric's mean and interval over
    the seeds (``interval``); the paper's values beside; every fit; the tuning, where asked.
    ``to_json()`` is the report folder's ``table-v.json``."""

    dataset: str
    seeds: int
    classes: tuple[str, ...]
    models: tuple[str, ...]
    options: dict[str, Any]  # the common training options
    overrides: dict[str, dict[str, Any]]  # per model: its own settings (given or tuned)
    wall_s: float
    table: dict[str, dict[str, dict[str, dict[str, Any]]]]  # class -> model -> metric -> interval
    per_run_are: dict[str, dict[str, float]]  # model -> test run -> ARE (mean over seeds)
    run_slope_deg: dict[str, float | None]  # None: the data set has no slope input
    fits: tuple[tuple[str, str, int, int, float], ...]  # (model, slope class, seed, epochs run, train s)
    capped: int  # network fits that stopped at the epoch cap, not by early stopping
    tuning: dict[str, Any]
    figures: tuple[str, ...]
    markdown: str  # the table-v.md written

    def to_json(self) -> dict[str, Any]:
        keys = ("model", "slope_class", "seed", "epochs_run", "train_seconds")
        return {
            "dataset": self.dataset,
            "seeds": self.seeds,
            "classes": list(self.classes),
            "models": list(self.models),
            "options": self.options,
            "overrides": self.overrides,
            "wall_s": self.wall_s,
            "table": self.table,
            "paper": {m: {"are_pct": a, "loss": lo} for m, (a, lo) in PAPER.items()},
            "per_run_are": self.per_run_are,
            "run_slope_deg": self.run_slope_deg,
            "fits": [dict(zip(keys, f, strict=True)) for f in self.fits],
            "capped": self.capped,
            "tuning": self.tuning,
            "figures": list(self.figures),
            "markdown": self.markdown,
        }


def evaluate(
    dataset: str | Path,
    seeds: int = 3,
    models: tuple[str, ...] = tuple(SPECS),
    classes: tuple[str, ...] = CLASSES,
    opts: TrainOptions | None = None,
    workers: int = 2,
    out: str | Path | None = None,
    progress: bool = True,
    executor: str = "local",
    address: str | None = None,
    overrides: dict[str, dict[str, Any]] | None = None,
    tune_grid: dict[str, list[str]] | None = None,
) -> TableV:
    """``overrides`` per model: training options (lr, batch, ...) and the model's own settings
    (hidden, dropout, ...), say the result of ``workbench tune``; the others keep ``opts``.
    ``tune_grid``: every network is first tuned on the validation runs with this same grid and
    the same options (``workbench.model.tune``, the pooled runs, seed 0; test runs unseen), and
    its winner is its override (what ``overrides`` sets for a network wins over it)."""
    folder = Path(dataset)
    try:
        have = read_info(folder)["sets"]
    except AnalysisError as err:
        raise ModelError(str(err)) from None
    classes = tuple(c for c in classes if c in have)
    if not classes:
        raise ModelError(f"{folder}: none of the slope classes {', '.join(CLASSES)} is in the data set")
    if seeds < 1:
        raise ModelError(" must be >= 1", param="seeds")
    base = opts or TrainOptions()
    tuning: dict[str, Any] = {}
    if tune_grid:
        overrides, tuning = _tuned(folder, models, tune_grid, base, overrides, workers, executor, address, progress)
    per_model = {m: split_overrides(m, (overrides or {}).get(m, {}), base) for m in models}
    for m in overrides or {}:
        if m not in models:
            raise ModelError(f" {m}: that model is not among --models ({', '.join(models)})", param="set")
    t0 = time.perf_counter()
    tasks = _fit_tasks(folder, models, classes, seeds, per_model)
    results = run_fits(folder, tasks, workers, executor, address, "table V" if progress else None)
    wall = time.perf_counter() - t0
    table = _table(results, models, classes, seeds)
    per_run, slopes = _per_run(results)
    dest = Path(out) if out else folder.parent.parent / "reports" / f"table-v-{folder.name}"
    dest.mkdir(parents=True, exist_ok=True)
    md = dest / "table-v.md"
    result = TableV(
        dataset=str(folder),
        seeds=seeds,
        classes=classes,
        models=models,
        options={k: v for k, v in base.__dict__.items() if k not in ("slope_class", "seed")},
        overrides={m: v for m, v in (overrides or {}).items() if v},
        wall_s=round(wall, 1),
        table=table,
        per_run_are={m: {rid: float(np.mean(v)) for rid, v in d.items()} for m, d in per_run.items()},
        run_slope_deg=slopes,
        fits=tuple((r.model, r.slope_class, r.seed, r.epochs_run, r.train_seconds) for r in results),
        capped=sum(r.model in NETWORKS and r.epochs_run >= per_model[r.model].epochs for r in results),
        tuning=tuning,
        figures=(),
        markdown=str(md),
    )
    result = replace(result, figures=tuple(figures(result, dest)))
    write_text_atomic(md, markdown(result))
    write_text_atomic(dest / "table-v.json", json.dumps(result.to_json(), indent=1))
    return result


def _fit_tasks(
    folder: Path, models: tuple[str, ...], classes: tuple[str, ...], seeds: int, per_model: dict[str, TrainOptions]
) -> list[dict[str, Any]]:
    """One fit per seed, slope class and network, the slow networks first (so the pool never
    waits on one long job at the end)."""
    root = models_dir(folder) / f"table-v-{folder.name}"
    return [
        {
            "dataset": str(folder),
            "model": m,
            "opts": TrainOptions(**{**per_model[m].__dict__, "slope_class": c, "seed": s}),
            "out": str(root / f"{c}-{m}-s{s}"),
        }
        for s in range(seeds)
        for c in classes
        for m in sorted(models, key=lambda n: SLOW_FIRST.index(n) if n in SLOW_FIRST else len(SLOW_FIRST))
    ]


def _per_run(results: list[Trained]) -> tuple[dict[str, dict[str, list[float]]], dict[str, float | None]]:
    """Each network's test ARE per run (one value a seed) and each test run's slope."""
    per_run: dict[str, dict[str, list[float]]] = {}
    slopes: dict[str, float | None] = {}
    for r in results:
        for rid, are in r.test_are_per_run.items():
            per_run.setdefault(r.model, {}).setdefault(rid, []).append(are)
            slopes[rid] = r.test_slope_per_run[rid]
    return per_run, slopes


def _table(
    results: list[Trained], models: tuple[str, ...], classes: tuple[str, ...], seeds: int
) -> dict[str, dict[str, Any]]:
    """Per class (and "all": every test run scored by its own class's model, windows pooled)
    and model: each metric's mean and interval over the seeds."""
    table: dict[str, dict[str, Any]] = {}
    for c in (*classes, "all"):
        table[c] = {}
        for m in models:
            runs = [r for r in results if r.model == m and c in ("all", r.slope_class)]
            entry: dict[str, Any] = {}
            for k in METRICS:
                if c == "all":
                    per_seed = []
                    for s in range(seeds):
                        rs = [r for r in runs if r.seed == s]
                        w = np.array([r.test_windows for r in rs], dtype=np.float64)
                        v = np.array([r.test[k] for r in rs])
                        # RMSE pools as a root of the weighted mean square
                        per_seed.append(
                            float(np.sqrt(np.average(v**2, weights=w)))
                            if k == "rmse"
                            else float(np.average(v, weights=w))
                        )
                    entry[k] = interval(per_seed)
                else:
                    entry[k] = interval([r.test[k] for r in sorted(runs, key=lambda r: r.seed)])
            table[c][m] = entry
    return table


def _tuned(
    folder: Path,
    models: tuple[str, ...],
    grid: dict[str, list[str]],
    base: TrainOptions,
    overrides: dict[str, dict[str, Any]] | None,
    workers: int,
    executor: str,
    address: str | None,
    progress: bool,
) -> tuple[dict[str, dict[str, Any]], dict[str, Any]]:
    """Every network of ``models`` tuned with the same ``grid`` and options on the validation
    runs: (the overrides with each winner, what each tuning tried and chose)."""
    cls = "pooled" if "pooled" in read_info(folder)["sets"] else CLASSES[0]
    out = {m: dict(v) for m, v in (overrides or {}).items()}
    tuning: dict[str, Any] = {}
    for m in models:
        if m not in NETWORKS:
            continue
        res = tune(
            folder,
            m,
            grid,
            TrainOptions(**{**base.__dict__, "slope_class": cls, "seed": 0}),
            workers,
            models_dir(folder) / f"table-v-tune-{folder.name}-{m}",
            progress,
            executor,
            address,
        )
        out[m] = {**res.best.settings, **out.get(m, {})}
        tuning[m] = {
            "set": res.set,
            "slope_class": cls,
            "trials": [
                {
                    "settings": t.settings,
                    "val_are_pct": t.val_are_pct,
                    "val_loss": t.val_loss,
                    "epochs_run": t.epochs_run,
                }
                for t in res.trials
            ],
            "wall_s": res.wall_s,
        }
    return out, tuning


def _fmt(e: dict[str, Any], digits: int) -> str:
    lo, hi = e["ci95"]
    return f"{e['mean']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def markdown(result: TableV) -> str:
    lines = []
    tuning = result.tuning
    for m, v in result.overrides.items():
        settings = ", ".join(f"{k}={x}" for k, x in v.items())
        how = f"tuned on the {tuning[m]['slope_class']} validation runs" if m in tuning else "given"
        lines += [f"{SPECS[m].label}: {settings} ({how}; the other models: the common options)", ""]
    for c, rows in result.table.items():
        title = {"updown": "flat, uphill and downhill runs", "cross": "longitudinal (cross) slope runs"}.get(
            c, "all test runs, each scored by its own class's model"
        )
        lines += [
            f"### {c}: {title}",
            "",
            "| model | ARE % (mean [95% CI]) | loss | MAE rad/s | RMSE rad/s | paper ARE % | paper loss |",
            "|---|---|---|---|---|---|---|",
        ]
        order = sorted(rows, key=lambda m: rows[m]["are_pct"]["mean"])
        for m in order:
            e = rows[m]
            pa, pl = PAPER.get(m, (None, None))
            lines.append(
                f"| {SPECS[m].label} | {_fmt(e['are_pct'], 2)} | {_fmt(e['loss'], 3)} | {_fmt(e['mae'], 3)} | "
                f"{_fmt(e['rmse'], 3)} | {pa if pa is not None else '-'} | {pl if pl is not None else '-'} |"
            )
        lines.append("")
    alt = ("Fig. 11: ARE against slope angle", "Fig. 12: per-run ARE by model")
    lines += [f"![{a}]({Path(f).name})" for a, f in zip(alt, result.figures, strict=False)]
    if not result.figures:
        lines.append("Fig. 11 and Fig. 12 compare the networks; none of them was fitted here.")
    return "\n".join(lines) + "\n"


def figures(result: TableV, dest: Path) -> list[str]:
    # the paper's six networks; the non-neural floors (ARE near 100% and more) are in the table
    models = [m for m in result.models if m in result.per_run_are and m in NETWORKS]
    if not models:
        return []  # Fig. 11 and 12 compare the networks; the markdown says none was fitted
    plt = pyplot()
    slopes = result.run_slope_deg
    out = []
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for m in models:
        pts: dict[float, list[float]] = {}
        for rid, are in result.per_run_are[m].items():
            slope = slopes[rid]
            if slope is not None:
                pts.setdefault(round(abs(slope) / 2.5) * 2.5, []).append(are)
        xs = sorted(pts)
        ax.plot(
            xs,
            [float(np.mean(pts[x])) for x in xs],
            marker="o",
            lw=2.5 if m == "attention_lstm" else 1.2,
            label=SPECS[m].label,
        )
    ax.set_xlabel("slope angle |deg| (test runs, 2.5 deg bins)")
    ax.set_ylabel("ARE (%)")
    ax.set_title("Fig. 11: ARE against slope angle")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    out.append(str(save_figure(fig, dest / "fig11-are-vs-slope.png", dpi=120)))
    fig, ax = plt.subplots(figsize=(8, 4.2))
    data = [list(result.per_run_are[m].values()) for m in models]
    ax.violinplot(data, showmedians=True)
    ax.set_xticks(range(1, len(models) + 1), [SPECS[m].label for m in models], rotation=20, fontsize=8)
    ax.set_ylabel("ARE per test run (%)")
    ax.set_title("Fig. 12: per-run ARE by model")
    ax.grid(alpha=0.3, axis="y")
    out.append(str(save_figure(fig, dest / "fig12-are-violin.png", dpi=120)))
    return out
