"""``train``, ``tune`` and ``dagger``: learned drivers from data sets and from the simulator."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from workbench.cli.options import (
    Parents,
    at_least,
    cluster,
    dataset,
    json_flag,
    settings,
    slope_class,
    training,
)
from workbench.core.config import Config
from workbench.core.text import table, to_json

EXAMPLES: dict[str, tuple[str, ...]] = {
    "train": (
        "workbench train --dataset camp/datasets/v1 --model attention_lstm",
        "workbench train --dataset camp/datasets/v1 --model ridge --slope-class updown --json",
    ),
    "dagger": (
        "workbench dagger --dataset camp/datasets/w40 --model attention_lstm --rounds 3 --episodes 100 --out camp/models/dagger-att",
        "workbench dagger --dataset camp/datasets/w40 --model lstm --mode dart --noise 0.5 --out camp/models/dart-lstm",
    ),
    "tune": (
        "workbench tune --dataset camp/datasets/w40 --model attention_lstm --grid hidden=64,128 "
        "--grid dropout=0,0.2 --batch 256 --stride 20",
    ),
}


def train_options(args: argparse.Namespace, **extra: Any) -> Any:
    """The TrainOptions of the training flags (``options.training``)."""
    from workbench.model.train import TrainOptions  # noqa: PLC0415

    return TrainOptions(
        epochs=args.epochs,
        lr=args.lr,
        batch=args.batch,
        patience=args.patience,
        stride=args.stride,
        threads=args.threads,
        **extra,
    )


def cmd_train(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.fits import split_overrides  # noqa: PLC0415
    from workbench.model.train import train  # noqa: PLC0415

    opts = train_options(args, slope_class=args.slope_class, seed=args.seed)
    if args.arch:
        opts = split_overrides(args.model, settings(args.arch, "--arch"), opts)
    m = train(args.dataset, args.model, opts, out=args.out, config=cfg, progress=not args.json)
    if args.json:
        print(to_json(m))
        return 0
    print(
        f"{m.label} on {m.slope_class} ({m.train_windows} training windows): "
        f"{m.epochs_run} epochs (best {m.best_epoch}), {m.train_seconds:.1f} s"
    )
    splits = (("val", m.val), ("test", m.test))
    print(table([{"split": s, **{k: sc[k] for k in ("are_pct", "loss", "mae", "rmse")}} for s, sc in splits]))
    print(f"checkpoint {m.checkpoint}" + (f", ONNX {m.onnx}" if m.onnx else " (no onnx package: no ONNX export)"))
    return 0


def cmd_tune(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.tune import parse_grid, tune  # noqa: PLC0415

    res = tune(
        args.dataset,
        args.model,
        parse_grid(args.grid),
        opts=train_options(args, slope_class=args.slope_class, seed=args.seed),
        workers=args.workers,
        out=args.out,
        progress=not args.json,
        executor=args.executor,
        address=args.address,
    )
    if args.json:
        print(to_json(res))
        return 0
    print(Path(res.folder, "tune.md").read_text().rstrip())
    print(f"\n{len(res.trials)} trials in {res.wall_s:.0f} s; wrote {res.folder}/tune.md and tune.json")
    return 0


def _round_training(args: argparse.Namespace) -> Any:
    """DAgger's per-round training options: its defaults, with the flags given."""
    from workbench.model.dagger import ROUND_TRAINING  # noqa: PLC0415
    from workbench.model.fits import split_overrides  # noqa: PLC0415

    t = ROUND_TRAINING
    t = dataclasses.replace(
        t,
        batch=args.batch or t.batch,
        lr=args.lr or t.lr,
        epochs=args.epochs or t.epochs,
        stride=args.stride or t.stride,
        threads=args.threads,
    )
    return split_overrides(args.model, settings(args.arch, "--arch"), t) if args.arch else t


def cmd_dagger(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.dagger import DaggerOptions, dagger  # noqa: PLC0415

    opts = DaggerOptions(
        preset=args.preset,
        rounds=args.rounds,
        episodes=args.episodes,
        beta0=args.beta,
        decay=args.beta_decay,
        mode=args.mode,
        noise=args.noise,
        select=args.select,
        backend=args.backend,
        workers=args.workers,
        seed=args.seed,
        executor=args.executor,
        address=args.address,
        train=_round_training(args),
        first_epochs=args.first_epochs,
        init=args.init,
    )
    m = dagger(args.dataset, args.model, args.out, opts, cfg, args.slope_class, progress=not args.json)
    if args.json:
        rounds = [{k: v for k, v in r.to_json().items() if k != "history"} for r in m.rounds]
        print(to_json({k: v for k, v in m.to_json().items() if k != "rounds"} | {"rounds": rounds}))
        return 0
    rows = [
        {
            "round": r.round,
            "beta": r.beta,
            "episodes": r.episodes,
            "train windows": r.train_windows,
            "val loss": r.val["loss"],
            "select success": f"{r.select['successes']}/{r.select['runs']}" if r.select else "-",
            "rollout s": r.rollout_seconds,
            "train s": r.train_seconds,
        }
        for r in m.rounds
    ]
    print(table(rows))
    print(
        f"model: {m.checkpoint} (round {m.chosen_round}, the best on the selection scenarios; "
        f"every round under {args.out}/round-N, metrics.json lists them)"
    )
    return 0


def register(sub: Any, parents: Parents) -> None:
    p = sub.add_parser(
        "train", help="train one model on a data set (checkpoint, ONNX, metrics.json)", parents=parents.plain()
    )
    dataset(p)
    p.add_argument("--model", required=True, help="attention_lstm, gru, lstm, lstm_cnn, rnn, bp, ridge or lookup")
    slope_class(p)
    p.add_argument("--seed", type=at_least(0), default=0, help="seed of the weights and the batch order (default 0)")
    p.add_argument(
        "--out", default=None, metavar="DIR", help="default: CAMPAIGN/models/<dataset>-<class>-<model>-s<seed>"
    )
    training(p)
    p.add_argument(
        "--arch",
        default=None,
        metavar="K=V,...",
        help="the model's settings, say hidden=128,dropout=0.1 (see 'workbench tune')",
    )
    json_flag(p)
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "tune",
        help="choose a network's settings on the validation runs (a grid, one fit per combination)",
        description="Trains MODEL once for every combination of the --grid values (model settings such as "
        "hidden, attention, dropout, layers; training options such as lr, batch, patience) and ranks them by "
        "validation ARE. The test runs play no part: every trial's test scores are dropped. The winner is "
        "printed as a --set for 'evaluate table-v'.",
        parents=parents.plain(),
    )
    dataset(p)
    p.add_argument("--model", required=True, help="a network: attention_lstm, gru, lstm, lstm_cnn, rnn or bp")
    p.add_argument(
        "--grid",
        action="append",
        required=True,
        metavar="KEY=V1,V2",
        help="values to try for one setting (repeat for more settings)",
    )
    slope_class(p)
    p.add_argument("--seed", type=at_least(0), default=0, help="seed of every trial (default 0)")
    p.add_argument("--workers", type=at_least(1), default=2, help="trials in parallel (default 2)")
    p.add_argument("--out", default=None, metavar="DIR", help="default: CAMPAIGN/models/tune-<dataset>-<class>-<model>")
    training(p)
    cluster(p)
    json_flag(p)
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser(
        "dagger",
        help="DAgger (or DART) in the simulator: the model drives, the expert labels, retrain",
        description="Round 0 trains on the data set; each later round lets the current model drive (mixed with "
        "the expert by a decaying beta) on fresh seeds, labels every control step with the expert's command, "
        "adds the windows and retrains from the last weights. Every round is kept under OUT/round-N; run the same "
        "command again to resume an interrupted run.",
        parents=parents.simulating(),
    )
    dataset(p)
    p.add_argument("--model", required=True, help="a network: attention_lstm, gru, lstm, lstm_cnn, rnn or bp")
    p.add_argument("--preset", default="paper-500", help="where the rollouts drive (default paper-500; hard-300)")
    p.add_argument("--rounds", type=at_least(1), default=3, metavar="R", help="rounds after round 0 (default 3)")
    p.add_argument("--episodes", type=at_least(1), default=100, metavar="N", help="rollouts per round (default 100)")
    p.add_argument("--beta", type=float, default=0.5, help="the expert's share in round 1 (default 0.5)")
    p.add_argument("--beta-decay", type=float, default=0.5, help="beta is multiplied by this each round (default 0.5)")
    p.add_argument(
        "--mode", default="dagger", choices=("dagger", "dart"), help="dagger (default) or dart (noisy expert rollouts)"
    )
    p.add_argument("--noise", type=float, default=0.5, metavar="RAD_S", help="DART: command noise, rad/s (default 0.5)")
    p.add_argument(
        "--select", type=at_least(0), default=40, metavar="N", help="closed-loop scenarios scored each round"
    )
    slope_class(p)
    p.add_argument("--backend", default="physics", choices=("physics", "kinematic"), help="default physics")
    p.add_argument("--workers", type=at_least(1), default=2, help="rollouts in parallel (default 2)")
    p.add_argument("--threads", type=at_least(1), default=2, help="torch threads for training (default 2)")
    p.add_argument("--batch", type=at_least(1), default=None, help="training batch (default 256)")
    p.add_argument("--lr", type=float, default=None, help="Adam's learning rate (default 0.005, the paper's)")
    p.add_argument("--epochs", type=at_least(1), default=None, help="at most N epochs per round (default 40)")
    p.add_argument(
        "--first-epochs", type=at_least(1), default=60, metavar="N", help="at most N epochs in round 0 (default 60)"
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="round 0 is this checkpoint (same network trained on --dataset) instead of a new training",
    )
    p.add_argument("--stride", type=at_least(1), default=None, help="an epoch visits every K-th window (default 4)")
    p.add_argument(
        "--arch", default=None, metavar="K=V,...", help="the network's settings, say hidden=128 (see 'workbench tune')"
    )
    p.add_argument("--seed", type=at_least(0), default=0, help="seed of the weights and the mixing (default 0)")
    p.add_argument("--out", required=True, metavar="MODELDIR", help="where the rounds and the final model go")
    cluster(p)
    json_flag(p)
    p.set_defaults(func=cmd_dagger)
