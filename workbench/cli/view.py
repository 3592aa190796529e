"""``view``, ``live``, ``export`` and ``demo``: runs shown in rerun and Foxglove, a vehicle
recorded live, the files other tools need, and the guided tour."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from workbench.cli.options import Parents, json_flag, viewer
from workbench.core.config import Config
from workbench.core.text import table, to_json

if TYPE_CHECKING:
    from workbench.live.session import LiveReport

EXAMPLES: dict[str, tuple[str, ...]] = {
    "view": (
        "workbench view camp/runs/run-00004.mcap",
        "workbench view field1-sim.mcap --compare camp/runs/field-1.mcap --save overlay.rrd",
        "workbench view --campaign camp --filter \"condition = 4 AND outcome <> 'success'\"",
        "workbench view camp/runs/run-00004.mcap --serve-web --port 9090",
    ),
    "live": (
        "workbench live --source mavlink:udp:0.0.0.0:14550 --out rover.mcap --view spawn",
        "workbench live --source witmotion:/dev/ttyUSB0:115200 --out imu.mcap",
        "workbench live --source sim:field-1 --out sim.mcap --view serve --duration 30",
    ),
    "export ros2-package": ("workbench export ros2-package --out ~/ros2_ws/src",),
    "export foxglove-layout": ("workbench export foxglove-layout --out workbench-layout.json",),
    "demo": ("workbench demo --quick", "workbench demo --out demo_out"),
}


def cmd_view(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.viz.data import ViewError  # noqa: PLC0415
    from workbench.viz.recording import build, save  # noqa: PLC0415

    rec, bp, notes, runs, default = build(cfg, args.run, args.campaign, args.compare, args.filter)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    if args.spawn:
        try:
            rec.spawn(default_blueprint=bp)
        except Exception as err:
            raise ViewError(
                f"could not start the rerun viewer ({err}); use --save OUT.rrd and open it elsewhere"
            ) from None
        rec.flush()
        print(f"sent {len(runs)} run(s) to a rerun viewer")
        return 0
    out = save(rec, bp, args.save or default)
    if args.serve_web:
        from workbench.viz.serve import serve_until_interrupted  # noqa: PLC0415

        serve_until_interrupted(out, args.bind, args.port, args.grpc_port)
        return 0
    size = out.stat().st_size
    if args.json:
        print(to_json({"recording": str(out), "bytes": size, "runs": [r.run_id for r in runs], "notes": notes}))
    else:
        print(f"wrote {out} ({size / 1e6:.1f} MB, {len(runs)} run(s)); open it with: rerun {out}")
    return 0


def _live_report(rep: LiveReport) -> None:
    print(file=sys.stderr)
    print(f"{rep.output}: {rep.source}, {rep.seconds:.1f} s, stopped by {rep.stopped_by}")
    print(table([{"topic": t, "written": n} for t, n in sorted(rep.written.items())]))
    q = {k: sum(v.values()) for k, v in rep.quarantined.items()}
    if q:
        print("quarantined: " + ", ".join(f"{k} {n}" for k, n in q.items()))
    if rep.not_mapped:
        print("not mapped (not written): " + ", ".join(f"{k} {n}" for k, n in rep.not_mapped.items()))
    c = rep.clock
    print(
        f"clock offset {c.offset_s if c.offset_s is not None else '-'} s, restarts {c.restarts}; "
        f"DSE max {rep.stability.dse_max:.2f}, alarms {rep.stability.alarms_raised}"
    )


def cmd_live(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.live.session import run_live  # noqa: PLC0415
    from workbench.live.sinks import FoxgloveSink, open_sinks  # noqa: PLC0415

    sinks = open_sinks(
        cfg, args.out, args.view, args.bind, args.port, args.grpc_port, args.foxglove_port if args.foxglove else None
    )
    for s in sinks:
        if isinstance(s, FoxgloveSink):
            print(f"Foxglove: open connection {s.url}", flush=True)
        elif args.view and args.view[0] == "serve":
            print(f"live view: open {s.url}", flush=True)
    rep = run_live(args.source, args.out, cfg, duration_s=args.duration, sinks=sinks, status=not args.quiet)
    if args.json:
        print(to_json(rep))
    else:
        _live_report(rep)
    return 0


def cmd_export_ros2(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.interop import write_package  # noqa: PLC0415

    root = write_package(args.out)
    print(f"wrote the ROS 2 interface package {root} (build it with colcon: see {root / 'README.md'})")
    return 0


def cmd_export_layout(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.interop import write_layout  # noqa: PLC0415

    out = write_layout(args.out, cfg)
    print(f"wrote {out}: in Foxglove, Layouts > Import from file, then open a run's MCAP")
    return 0


def cmd_demo(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.demo import run_demo  # noqa: PLC0415

    return run_demo(Path(args.out), cfg, quick=args.quick)


def register(sub: Any, parents: Parents) -> None:
    p = sub.add_parser(
        "view",
        help="a rerun recording of a run, a run over its twin (--compare), or a campaign",
        parents=parents.plain(),
        description="Build a rerun recording (3D scene, sonar, attitude/DSE/track plots, expert phase) with its "
        "default blueprint. By default it is saved to CAMPAIGN/recordings/<run>.rrd; --spawn opens a viewer, "
        "--serve-web serves it to a browser.",
    )
    p.add_argument("run", nargs="?", metavar="RUN.mcap", help="the run to show (or give --campaign)")
    p.add_argument(
        "--compare", metavar="OTHER.mcap", help="lay a second run over the first, aligned as 'analyze compare' aligns"
    )
    p.add_argument(
        "--campaign",
        metavar="DIR|URI",
        help="every run of a campaign (a folder, or a URI read from a checked copy in the cache) in one recording, "
        "one subtree per run",
    )
    p.add_argument(
        "--filter",
        metavar="EXPR",
        help="with --campaign: a WHERE condition over catalog.parquet columns (comparisons, AND/OR/NOT, IN, BETWEEN, "
        "LIKE, IS NULL, abs/round/lower/upper/length), e.g. \"condition = 4 AND outcome <> 'success'\"",
    )
    dest = p.add_mutually_exclusive_group()
    dest.add_argument("--save", metavar="OUT.rrd", help="write the recording here")
    dest.add_argument("--spawn", action="store_true", help="send it to a rerun viewer started here")
    dest.add_argument(
        "--serve-web", action="store_true", help="save it, then serve it to a web browser (blocks until Ctrl-C)"
    )
    viewer(p, "with --serve-web", "with --serve-web")
    json_flag(p)
    p.set_defaults(func=cmd_view)

    p = sub.add_parser(
        "live",
        help="log a running vehicle (MAVLink, a serial IMU) or the simulator to MCAP, with the DSE alarm online",
        description="Record a live source into RUN.mcap as it arrives (a chunk at least every second; SIGKILL "
        "leaves RUN.mcap.part for 'workbench recover'), compute the DSE on every IMU sample, raise "
        "/stability/alarm at 80%% and 100%% of critical, and show it in rerun or Foxglove.",
        parents=parents.simulating(),
    )
    p.add_argument(
        "--source",
        required=True,
        metavar="SPEC",
        help="mavlink:udp:HOST:PORT, mavlink:serial:DEV:BAUD, witmotion:DEV:BAUD, sim:PRESET[@SPEED] or "
        "replay:RUN.mcap[@SPEED]",
    )
    p.add_argument("--out", required=True, metavar="RUN.mcap", help="the recording")
    p.add_argument(
        "--view",
        nargs="+",
        metavar="MODE",
        default=None,
        help="rerun: spawn (a local viewer), connect URL (a running one), or serve (a web viewer on --bind)",
    )
    viewer(p, "with --view serve / --foxglove", "with --view serve")
    p.add_argument("--foxglove", action="store_true", help="also serve Foxglove's WebSocket protocol (foxglove-sdk)")
    p.add_argument("--foxglove-port", type=int, default=8765, metavar="N", help="default 8765")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    json_flag(p, "print the integrity report as JSON at the end")
    p.set_defaults(func=cmd_live)

    p = sub.add_parser(
        "export", help="files other tools need: the ROS 2 message package, a Foxglove layout", parents=parents.plain()
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "ros2-package",
        help="the workbench_msgs ROS 2 interface package (so that ros2 bag play publishes every topic)",
        parents=parents.plain(),
    )
    q.add_argument("--out", default=".", metavar="DIR", help="folder to write workbench_msgs/ into (default: here)")
    q.set_defaults(func=cmd_export_ros2)
    q = psub.add_parser(
        "foxglove-layout", help="a Foxglove layout for a run (3D, attitude, DSE, tracks)", parents=parents.plain()
    )
    q.add_argument("--out", default="workbench-layout.json", metavar="FILE", help="default: workbench-layout.json")
    q.set_defaults(func=cmd_export_layout)

    p = sub.add_parser(
        "demo", help="run the main job: a campaign of runs, checked with doctor", parents=parents.plain()
    )
    p.add_argument("--out", default="demo_out", metavar="DIR", help="campaign folder (default: demo_out)")
    p.add_argument("--quick", action="store_true", help="fewer runs")
    p.set_defaults(func=cmd_demo)
