"""``twin replay`` and ``twin fit``: a logged run's twin in the simulator."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from workbench.cli.options import Parents, backend, json_flag
from workbench.core.config import Config
from workbench.core.text import table, to_json

if TYPE_CHECKING:
    from workbench.twin import TwinFit

EXAMPLES: dict[str, tuple[str, ...]] = {
    "twin replay": (
        "workbench twin replay tb/runs/turtlebot.mcap --vehicle turtlebot3-burger --out twin.mcap",
        "workbench twin replay camp/runs/field-1-rig.mcap --backend physics --out rig-twin.mcap",
    ),
    "twin fit": (
        "workbench twin fit tb/runs/turtlebot.mcap --vehicle turtlebot3-burger --out tb-fitted.toml",
        "workbench twin fit camp/runs/field-1-rig.mcap --backend physics --params shear_modulus_m --out rig.toml --json",
    ),
}


def cmd_twin_replay(args: argparse.Namespace, cfg: Config) -> int:
    from sims.replay import write_twin  # noqa: PLC0415

    res = write_twin(args.run, cfg, args.out, args.backend)
    if args.json:
        print(to_json(res))
        return 0
    print(
        f"{res.twin}: {res.backend} twin of {res.replay_of} ({res.vehicle}), {res.duration_s:.1f} s "
        f"driven by {res.commands_count} commands from {res.commands}"
    )
    print(f"compare it: workbench analyze compare {res.twin} {args.run} --window 5")
    return 0


def _held_out_rows(res: TwinFit) -> list[dict[str, Any]]:
    return [
        {
            "held out": which,
            "windows": h.windows,
            "heading err median deg": h.heading_error_deg.median,
            "p90": h.heading_error_deg.p90,
            "speed ARE % median": h.speed_are_pct,
            "speed ARE % p90": h.speed_are_p90_pct,
            "yaw rate RMSE": h.yaw_rate_rmse_rad_s,
        }
        for which, h in ((w, res.held_out[w]) for w in ("nominal", "fitted"))
    ]


def cmd_twin_fit(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.twin import fit_and_write  # noqa: PLC0415

    params = [p.strip() for p in args.params.split(",")] if args.params else None
    res = fit_and_write(args.runs, cfg, args.out, args.backend, params, args.train_fraction, args.window, args.force)
    if args.json:
        print(to_json(res.to_json()))
        return 0
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(
        f"{res.backend} twin of {res.vehicle} fitted on the first {res.train_fraction:.0%} of "
        f"{len(res.runs)} run(s) ({res.fit.residuals} residuals, {res.fit.evaluations} evaluations)"
    )
    rows = [
        {
            "parameter": n,
            "nominal": p.nominal,
            "fitted": p.value,
            "95% CI": f"{p.ci95[0]:.4g} .. {p.ci95[1]:.4g}" if p.ci95 else "-",
        }
        for n, p in res.params.items()
    ]
    print(table(rows))
    print(f"\nscored on the rest of each run in {res.window_s:g} s windows:")
    print(table(_held_out_rows(res)))
    print(f"verdict: {'fitted twin better' if res.fitted_better else 'fitted twin NOT better'} ({res.verdict})")
    print(
        f"\nwrote {args.out} ({res.written}); replay with: workbench twin replay RUN.mcap --vehicle {args.out} "
        "--out TWIN.mcap"
    )
    return 0


def register(sub: Any, parents: Parents) -> None:
    p = sub.add_parser(
        "twin", help="the twin of a logged run: replay its commands, fit it to logs", parents=parents.plain()
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "replay",
        help="drive the simulator with a run's recorded commands; write the twin's MCAP",
        description="Replay /tracks/cmd (or /cmd_vel) of RUN.mcap from its first state, on its own clock, "
        "commands held between samples; the twin's metadata names the run it replays.",
        parents=parents.simulating(),
    )
    q.add_argument("run", metavar="RUN.mcap", help="a run with recorded commands")
    backend(
        q, "kinematic", "kinematic (any vehicle; the actuator model of [drive]) or physics (tracked vehicles on soil)"
    )
    q.add_argument("--out", required=True, metavar="TWIN.mcap", help="where the twin goes")
    json_flag(q)
    q.set_defaults(func=cmd_twin_replay)

    q = psub.add_parser(
        "fit",
        help="identify the twin's parameters on the first part of runs, score it on the rest",
        description="Least-squares fit (scipy) of the twin's yaw rate and centre speed to the runs' on their "
        "first --train-fraction; 95%% intervals; nominal and fitted twins scored on the rest in windows. "
        "Writes a vehicle description that --vehicle reads.",
        parents=parents.simulating(),
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="runs with recorded commands")
    backend(q, "kinematic", "kinematic (default; fits the actuator model) or physics (fits soil values)")
    q.add_argument(
        "--params",
        default=None,
        metavar="A,B,...",
        help="what to fit: kinematic lag_s, gain, slip, effective_track_width_m (default lag_s,gain,"
        "effective_track_width_m); physics stiffness_n_per_m3, cohesion_pa, friction_angle_deg, shear_modulus_m "
        "(default shear_modulus_m,friction_angle_deg)",
    )
    q.add_argument(
        "--force",
        action="store_true",
        help="write the fitted values even when the fitted twin is not better than the nominal one on the "
        "held-out windows",
    )
    q.add_argument(
        "--train-fraction", type=float, default=0.6, metavar="F", help="fit on the first F of each run (default 0.6)"
    )
    q.add_argument("--window", type=float, default=5.0, metavar="S", help="held-out windows of S s (default 5)")
    q.add_argument("--out", required=True, metavar="FITTED.toml", help="the fitted vehicle description")
    json_flag(q)
    q.set_defaults(func=cmd_twin_fit)
