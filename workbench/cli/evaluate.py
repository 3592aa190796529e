"""``evaluate table-v|dataset|closed-loop``: learned models scored open-loop and in the simulator."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from workbench.cli.model import train_options
from workbench.cli.options import Parents, at_least, backend, cluster, dataset, json_flag, settings, training
from workbench.core.config import Config
from workbench.core.errors import WorkbenchError
from workbench.core.text import table, to_json

EXAMPLES: dict[str, tuple[str, ...]] = {
    "evaluate table-v": (
        "workbench evaluate table-v --dataset camp/datasets/v1 --seeds 3 --workers 2",
        "workbench evaluate table-v --dataset camp/datasets/v1 --tune-grid hidden=32,64,128 --stride 20",
    ),
    "evaluate dataset": (
        "workbench evaluate dataset --model camp/models/v1-pooled-ridge-s0 --dataset camp/datasets/v1",
    ),
    "evaluate closed-loop": (
        "workbench evaluate closed-loop --model camp/models/v1-pooled-ridge-s0 --preset paper-500 --runs 50",
        "workbench evaluate closed-loop --model field/models/tb3-pooled-lstm-s0 --twin tb3-fitted.toml "
        "--dataset field/datasets/tb3",
    ),
}


def _model_sets(items: list[str]) -> dict[str, dict[str, str]]:
    """``--set attention_lstm:hidden=128,lr=0.002`` (repeatable) -> per-model settings."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        model, sep, rest = item.partition(":")
        if not sep or not model.strip():
            raise WorkbenchError(f"--set {item!r}: write MODEL:KEY=VALUE[,...] (say attention_lstm:hidden=128)")
        out.setdefault(model.strip(), {}).update(settings(rest, "--set"))
    return out


def cmd_evaluate_table_v(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model import table_v  # noqa: PLC0415
    from workbench.model.tune import parse_grid  # noqa: PLC0415

    res = table_v.evaluate(
        args.dataset,
        seeds=args.seeds,
        models=tuple(args.models.split(",")) if args.models else tuple(table_v.SPECS),
        classes=tuple(args.classes.split(",")),
        opts=train_options(args),
        workers=args.workers,
        out=args.out,
        progress=not args.json,
        executor=args.executor,
        address=args.address,
        overrides=_model_sets(args.set),
        tune_grid=parse_grid(args.tune_grid) if args.tune_grid else None,
    )
    if args.json:
        print(to_json({k: v for k, v in res.to_json().items() if k not in ("per_run_are", "run_slope_deg")}))
        return 0
    print(Path(res.markdown).read_text().split("![")[0].rstrip())
    print(f"\n{len(res.fits)} fits in {res.wall_s:.0f} s; wrote {res.markdown} and {len(res.figures)} figures")
    return 0


def cmd_evaluate_dataset(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.train import score  # noqa: PLC0415

    got = score(args.model, args.dataset, args.split)
    if args.json:
        print(to_json(got.to_json()))
        return 0
    print(f"{got.model} on {got.dataset} ({got.slope_class}, {got.split}: {got.windows} windows)")
    better = got.better_than_baseline

    def cell(v: float, iv: tuple[float, float]) -> str:
        return f"{v:.4g} [{iv[0]:.4g}, {iv[1]:.4g}]"

    rows = [
        {
            "score": k,
            "model": cell(got.scores[k], got.intervals[k].model),
            "constant action": cell(got.baseline[k], got.intervals[k].baseline),
            "better": ("yes" if better[k] else "no") if k in better else "",
        }
        for k in got.scores
    ]
    print(table(rows))
    print(f"95% intervals: {got.method}; better: the interval of baseline minus model lies above zero")
    return 0


def cmd_evaluate_twin_loop(args: argparse.Namespace) -> int:
    from workbench.model import twin_loop  # noqa: PLC0415

    if not args.dataset:
        raise WorkbenchError("--twin needs --dataset DIR: the data set whose held-out episodes give the start states")
    res = twin_loop.evaluate(args.model, args.twin, args.dataset, args.split).to_json()
    if args.json:
        print(to_json(res))
        return 0
    print(
        f"{res['checkpoint']} drives the twin {res['vehicle']} from the {res['split']} episodes of {res['dataset']} "
        f"(a {res['window']}-step window of the record first, then the twin's own state, {res['rate_hz']:g} Hz)"
    )
    keep = (
        "episode",
        "seconds",
        "path_m",
        "model_end_m",
        "model_max_m",
        "model_max_heading_deg",
        "replay_end_m",
        "replay_max_m",
        "replay_max_heading_deg",
    )
    print(table([{k: (round(r[k], 3) if isinstance(r[k], float) else r[k]) for k in keep} for r in res["table"]]))
    print("model_*: the learned driver in the loop; replay_*: the twin driving the recorded commands (its own floor)")
    for eid, why in res["skipped"].items():
        print(f"not driven: {eid}: {why}")
    return 0


def cmd_evaluate_closed_loop(args: argparse.Namespace, cfg: Config) -> int:
    if args.twin:
        return cmd_evaluate_twin_loop(args)
    if not args.preset:
        raise WorkbenchError("give --preset (the simulator's scenes) or --twin VEHICLE.toml --dataset DIR")
    from workbench.model import closed_loop  # noqa: PLC0415

    res = closed_loop.evaluate(
        args.model,
        preset=args.preset,
        runs=args.runs,
        seed_base=args.seed_base,
        backend=args.backend,
        workers=args.workers,
        config=cfg,
        progress=not args.json,
        executor=args.executor,
        address=args.address,
        test=args.test,
        again=args.again,
    )
    if args.json:
        print(to_json(res))
        return 0
    which = f"the {res.scenes} set" if res.scenes != "other" else "other scenes"
    print(
        f"{res.runs} scenarios of {res.preset} ({res.backend}), {which}: seeds {res.seed_base}+index, model vs expert"
    )
    if res.test_set is not None:
        ts = res.test_set
        print(f"test set use {ts['use']} of this model" + (" (a second look, --again)" if ts["again"] else ""))
    print(closed_loop.markdown(res))
    return 0


def register(sub: Any, parents: Parents) -> None:
    p = sub.add_parser(
        "evaluate", help="Table V comparison and closed-loop evaluation of learned models", parents=parents.plain()
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "table-v", help="every model on the same splits and seeds, per slope class", parents=parents.plain()
    )
    dataset(q)
    q.add_argument("--seeds", type=at_least(1), default=3, metavar="N", help="seeds 0..N-1 per model (default 3)")
    q.add_argument("--models", default=None, help="comma-separated subset (default: all eight)")
    q.add_argument("--classes", default="updown,cross", help="slope classes (default updown,cross, as the paper)")
    q.add_argument("--workers", type=at_least(1), default=2, help="fits in parallel, one thread each (default 2)")
    q.add_argument("--out", default=None, metavar="DIR", help="default: CAMPAIGN/reports/table-v-<dataset>")
    training(q)
    q.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODEL:K=V,...",
        help="one model's own settings and training options, say attention_lstm:hidden=128,lr=0.002 "
        "(the printout of 'workbench tune'); repeatable",
    )
    q.add_argument(
        "--tune-grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="first tune every network with this same grid on the validation runs (pooled, seed 0; as "
        "'workbench tune'), then fit each with its winner: one equal tuning budget (repeatable)",
    )
    cluster(q)
    json_flag(q)
    q.set_defaults(func=cmd_evaluate_table_v)

    q = psub.add_parser("dataset", help="score a trained checkpoint on a data set's split", parents=parents.plain())
    q.add_argument("--model", required=True, metavar="CKPT", help="model.pt (or its folder)")
    dataset(q)
    q.add_argument("--split", default="test", choices=("train", "val", "test"), help="default test")
    json_flag(q)
    q.set_defaults(func=cmd_evaluate_dataset)

    q = psub.add_parser(
        "closed-loop",
        help="a checkpoint drives the simulator; the expert drives the same seeds",
        parents=parents.simulating(),
    )
    q.add_argument("--model", required=True, metavar="CKPT", help="model.pt (or its folder) from 'workbench train'")
    q.add_argument("--preset", help="paper-500, hard-300, field-1, field-2 or field-3")
    q.add_argument(
        "--twin",
        metavar="VEHICLE.toml",
        help="instead of the simulator's scenes: drive this fitted twin ('twin fit') from the held-out episodes of "
        "--dataset, and report how far path and heading depart from the recorded runs",
    )
    q.add_argument("--dataset", metavar="DIR", help="with --twin: the data set the model was trained on")
    q.add_argument("--split", default="test", choices=("val", "test"), help="with --twin: the episodes (default test)")
    q.add_argument(
        "--runs",
        type=at_least(1),
        default=None,
        metavar="N",
        help="scenarios to drive (default 100; with --test every scene of the test set)",
    )
    q.add_argument(
        "--seed-base",
        type=at_least(0),
        default=None,
        help="scenario i gets seed BASE+i (default 100000: the selection set, where choices are made)",
    )
    q.add_argument(
        "--test",
        action="store_true",
        help="the test set instead: every scene of paper-500 (seeds 500000+) or hard-300 (600000+), "
        "once per model (recorded in the model's folder, test-set.json)",
    )
    q.add_argument("--again", action="store_true", help="with --test: score a model the test set has seen (stated)")
    backend(q, text="simulator backend (default physics)")
    q.add_argument("--workers", type=at_least(1), default=2, help="scenarios in parallel (default 2)")
    cluster(q)
    json_flag(q)
    q.set_defaults(func=cmd_evaluate_closed_loop)
