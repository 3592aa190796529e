"""``ingest``: field logs (and test days without a manifest) into contract MCAP."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from workbench import keep_freed_memory
from workbench.cli.options import Parents, cluster, json_flag, workers
from workbench.core.config import Config
from workbench.core.errors import WorkbenchError
from workbench.core.files import write_text_atomic
from workbench.core.text import to_json

if TYPE_CHECKING:
    from ingest.runner import IngestedRun

EXAMPLES: dict[str, tuple[str, ...]] = {
    "ingest": (
        "workbench ingest sample_logs/field-1 --campaign camp",
        "workbench ingest flight.ulg --campaign camp --topic /imu=sensor_combined",
        "workbench ingest logs/*.csv --campaign camp --mapping rig.toml --json",
    ),
}


def _topic_overrides(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        contract, sep, source = item.partition("=")
        if not sep or not contract.startswith("/") or not source:
            raise WorkbenchError(f"--topic {item!r}: use CONTRACT=SOURCE, e.g. --topic /imu=/imu/data_raw")
        out[contract] = source
    return out


def _dry_run(plans: list[Any], paths: list[str], as_json: bool) -> int:
    """Print the plan of every folder and write it as FOLDER/runs.toml."""
    from ingest import testday  # noqa: PLC0415

    for pl in plans:
        out = pl.folder / "runs.toml"
        write_text_atomic(out, testday.runs_toml(pl))
        if not as_json:
            print(testday.plan_text(pl))
            print(f"wrote {out}: edit it, then 'workbench ingest {pl.folder} --runs {out} --campaign DIR'")
    if as_json:
        print(to_json({"plans": [pl.to_json() for pl in plans], "not_planned": paths}))
    elif not plans:
        print("nothing to plan: --dry-run plans folders without a manifest.toml")
    return 0


def cmd_ingest(args: argparse.Namespace, cfg: Config) -> int:
    from ingest import testday  # noqa: PLC0415
    from ingest.report_text import json_rows, render  # noqa: PLC0415
    from workbench.core.catalog import staged  # noqa: PLC0415

    if not args.paths and not args.runs:
        raise WorkbenchError("give the files or folders to ingest (or --runs RUNS.toml)")
    if args.runs and args.dry_run:
        raise WorkbenchError("--dry-run proposes a runs file; --runs ingests one: give one of them")
    if args.dry_run and args.one_run_per_file:
        raise WorkbenchError("--dry-run plans the runs of a folder; it does not go with --one-run-per-file")
    planned: list[Any] = []
    refused: list[tuple[str, str]] = []
    paths = list(args.paths)
    if args.runs:
        planned, paths = testday.load_runs(args.runs), []
    elif not args.one_run_per_file:
        planned, paths, refused, plans = testday.day_runs(paths)
        if args.dry_run:
            return _dry_run(plans, paths, args.json)
    if args.campaign is None:
        raise WorkbenchError("--campaign DIR is needed to ingest (only --dry-run goes without it)")
    keep_freed_memory()  # a long log's buffers reused, not faulted in again (docs/decisions.md 42)
    with staged(args.campaign, progress=not args.json) as st:  # a URI campaign: through its copy
        rows = _ingest(args, paths, st.local, planned, refused)
    rows = [replace(r, path=st.url(r.path)) if r.path else r for r in rows]  # the runs where they landed
    if args.json:
        print(to_json({"campaign": str(args.campaign), "runs": json_rows(rows)}))
    else:
        print(render(rows))
    errors = [r for r in rows if r.status == "error"]
    if errors and not args.json:
        print(f"\n{len(errors)} of {len(rows)} runs could not be ingested", file=sys.stderr)
    return 1 if errors else 0


def _ingest(
    args: argparse.Namespace, paths: list[str], campaign: Path, planned: list[Any], refused: list[Any]
) -> list[IngestedRun]:
    from ingest.runner import ingest  # noqa: PLC0415

    return ingest(
        paths,
        campaign,
        runs=planned,
        refused=refused,
        fmt=None if args.format == "auto" else args.format,
        mapping=args.mapping,
        workers=args.workers,
        executor=args.executor,
        topics=_topic_overrides(args.topic),
        imu_mount=args.imu_mount,
        accel_convention=args.accel_convention,
        address=args.address,
        on_duplicate_id=args.on_duplicate_id,
    )


def register(sub: Any, parents: Parents) -> None:
    p = sub.add_parser(
        "ingest",
        help="field logs (CSV, ROS bags, ULog, DataFlash, WitMotion, .mat) into contract MCAP",
        description="Ingest files or folders into DIR/runs/*.mcap with an integrity report per source. "
        "A folder with a manifest.toml is one run of several files. A folder without one is a test day: "
        "split recordings are joined, files grouped into runs by the motion they share, their clocks "
        "aligned (--dry-run shows the plan and writes it as FOLDER/runs.toml; --runs FILE takes it back).",
        parents=parents.plain(),
    )
    p.add_argument("paths", nargs="*", metavar="PATH", help="files or folders")
    p.add_argument(
        "--campaign", metavar="DIR|URI", help="campaign folder (or URI) the runs go into (not needed with --dry-run)"
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="plan the runs of each folder without a manifest: print them, each file with its reason, and write "
        "FOLDER/runs.toml (nothing is ingested)",
    )
    p.add_argument(
        "--runs", metavar="RUNS.toml", help="ingest the runs of a runs file (as --dry-run wrote it, or edited)"
    )
    p.add_argument(
        "--one-run-per-file",
        action="store_true",
        help="no test-day plan: every file of a folder without a manifest is a run of its own",
    )
    p.add_argument("--format", default="auto", help="auto (detect) or csv, ulog, dataflash, rosbag, mat, witmotion")
    p.add_argument(
        "--mapping", metavar="FILE", help="TOML mapping (default: a shipped one whose source pattern matches)"
    )
    workers(p, 1, "runs ingested")
    cluster(p, "sources travel as bytes")
    p.add_argument(
        "--topic",
        action="append",
        metavar="CONTRACT=SOURCE",
        help="feed a contract topic from this source stream instead of the best-scoring one (repeatable), "
        "e.g. --topic /imu=/imu/data_raw or --topic /imu=IMU2",
    )
    p.add_argument(
        "--imu-mount",
        default="auto",
        metavar="auto|none|R,P,Y",
        help="the IMU's rotation to base_link: auto (default: found from the at-rest phases, applied when gravity is "
        "more than 10 deg off +z), none (as logged), or roll,pitch,yaw in degrees",
    )
    p.add_argument(
        "--accel-convention",
        default="auto",
        choices=["auto", "specific-force", "gravity"],
        help="what the accelerometer reports: auto (default: from the logged orientation, the gyro against the "
        "odometry's or GNSS's yaw, and the at-rest reading), specific-force (REP-145: +g on z when level) or "
        "gravity (-g on z when level: negated on ingest)",
    )
    p.add_argument(
        "--on-duplicate-id",
        default="refuse",
        choices=["refuse", "suffix", "replace"],
        help="a run whose id another run has (in this ingest, or in the campaign from other sources): refuse it "
        "(default: an error, nothing of it written), suffix it (ID-2, ID-3, ...) or replace the campaign's run",
    )
    json_flag(p, "the whole report per run: counts, mounting, choices, notes, warnings")
    p.set_defaults(func=cmd_ingest)
