"""``sim run`` and ``sim sweep``: closed-loop runs of the expert in the simulator."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from workbench.cli.options import Parents, at_least, backend, cluster, json_flag, workers
from workbench.core.config import Config
from workbench.core.store import is_uri
from workbench.core.text import table, to_json

EXAMPLES: dict[str, tuple[str, ...]] = {
    "sim run": (
        "workbench sim run --condition 4 --slope-kind uphill --slope 9 --out run.mcap",
        "workbench sim run --preset paper-500 --seed 17 --backend kinematic --out run17.mcap",
        "workbench sim run --preset field-1 --out field1-sim.mcap",
    ),
    "sim sweep": (
        "workbench sim sweep --preset paper-500 --campaign camp --limit 20 --backend kinematic",
        "workbench sim sweep --preset paper-500 --campaign camp --workers 2   # resumes where it stopped",
        "workbench sim sweep --preset table-vi --campaign t && workbench analyze peaks t --paper",
        "workbench sim sweep --preset paper-500 --campaign s3://bucket/camp --executor ray --address HEAD:6379",
    ),
}


def cmd_sim_run(args: argparse.Namespace, cfg: Config) -> int:
    from sims.campaign import simulate  # noqa: PLC0415
    from sims.scenario import requested  # noqa: PLC0415

    sc = requested(
        cfg,
        preset=args.preset,
        condition=args.condition,
        slope_kind=args.slope_kind,
        slope_deg=args.slope,
        seed=args.seed,
        ground=args.ground,
        roughness=args.roughness,
    )
    for warning in sc.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    row = simulate(sc, args.out, cfg, args.backend)
    if args.json:
        print(to_json(row))
        return 0
    print(f"{row['run_id']}: {row['outcome']} -> {row['path']}")
    print(table([{k: row[k] for k in ("min_clearance_m", "dse_max", "time_s", "path_length_m")}]))
    print(
        "dse_max is the online DSE (the controller's, as logged on /stability); 'analyze stability' adds the offline one"
    )
    return 0


def cmd_sim_sweep(args: argparse.Namespace, cfg: Config) -> int:
    from sims.sweep import success_table, sweep  # noqa: PLC0415

    res = sweep(
        args.preset,
        args.campaign,
        cfg,
        backend=args.backend,
        workers=args.workers,
        limit=args.limit,
        executor=args.executor,
        address=args.address,
    )
    if args.json:
        print(to_json(res.to_json()))
        return 1 if res.failed else 0
    n = len(res.runs)
    print(
        f"\n{args.preset}: {n} runs ({res.skipped} already done), {res.success} succeeded ({100 * res.success / max(1, n):.1f}%)"
    )
    if res.runs:
        print(table(success_table(res.runs)))
    for r in res.failed:
        print(f"task {r['run_id']} failed and was left out (run the sweep again to retry it): {r['error']}")
    for r in res.runs:
        if r.get("redone"):
            print(f"redone {r['run_id']}: its earlier file could not be trusted ({r['redone']})")
    if res.not_successful:
        print("\nnot successful:")
        print(table(res.not_successful, ["run_id", "outcome", "min_clearance_m", "dse_max", "time_s"]))
    print(f"\ncatalogue: {res.catalogue}")
    if is_uri(args.campaign):
        print(
            f"read it as it is: workbench analyze peaks {args.campaign}; workbench view --campaign {args.campaign}; "
            f"to export or report from it: workbench campaign pull {args.campaign} DIR"
        )
    return 1 if res.failed else 0


def register(sub: Any, parents: Parents) -> None:
    p = sub.add_parser("sim", help="simulate closed-loop runs", parents=parents.plain())
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "run",
        help="one closed-loop run to an MCAP file",
        description="One closed-loop run of the expert: a preset, or a scripted encounter of a Table I condition.",
        parents=parents.simulating(),
    )
    backend(q)
    q.add_argument(
        "--preset",
        metavar="NAME",
        help="a named scenario: paper-500 (--seed picks run 0..499), hard-300 (--seed picks run 0..299), field-1, "
        "field-2, field-3",
    )
    q.add_argument("--condition", type=int, metavar="N", help="Table I condition 1..15")
    q.add_argument(
        "--slope-kind",
        choices=["flat", "uphill", "downhill", "cross"],
        help="with --condition: which way the slope runs (default flat)",
    )
    q.add_argument(
        "--slope", type=float, default=None, metavar="DEG", help="slope angle, 0-45 deg (default 0 flat, 9 otherwise)"
    )
    q.add_argument(
        "--ground",
        choices=["plane", "ramp", "rough"],
        help="with --condition: a plane slope (default), the paper's test ramp, or a plane with seeded bumps",
    )
    q.add_argument(
        "--roughness",
        metavar="CLASS",
        help="ISO 8608 road class A (very good) .. E (very poor), seeded by --seed, with bumps and stones: laid "
        "over an encounter's ground, or replacing a field preset's class (E); paper-500 and hard-300 keep their own",
    )
    q.add_argument("--seed", type=at_least(0), default=0, metavar="S", help="randomisation seed (>= 0)")
    q.add_argument("--out", required=True, metavar="FILE.mcap", help="the run file to write")
    json_flag(q, "print the outcome as JSON")
    q.set_defaults(func=cmd_sim_run)

    q = psub.add_parser(
        "sweep",
        help="run a preset's runs into a campaign (resumable)",
        description="Run every run of a preset into DIR/runs/*.mcap and DIR/catalog.parquet; finished runs are skipped.",
        parents=parents.simulating(),
    )
    q.add_argument(
        "--preset",
        required=True,
        metavar="NAME",
        help="paper-500, hard-300, field-1, field-2, field-3, or table-vi (the three field presets on 30 roughness "
        "seeds each)",
    )
    q.add_argument(
        "--campaign",
        required=True,
        metavar="DIR|URI",
        help="campaign folder (created if missing), or a URI every node reaches (file:///mnt/shared/camp, "
        "s3://bucket/camp): the workers write the runs there, the driver the catalogue",
    )
    backend(q)
    workers(q, None, "runs")
    q.add_argument("--limit", type=at_least(1), default=None, metavar="N", help="only the first N runs")
    cluster(q)
    json_flag(q, "print the rows as JSON")
    q.set_defaults(func=cmd_sim_sweep)
