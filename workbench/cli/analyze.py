"""``analyze stability|peaks|compare|kinematics|vibration``: the analyses of runs."""

from __future__ import annotations

import argparse
import sys
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

from workbench.cli.options import Parents, json_flag
from workbench.core.config import Config
from workbench.core.errors import WorkbenchError
from workbench.core.text import table, to_json

if TYPE_CHECKING:
    from analysis.compare import Comparison

EXAMPLES: dict[str, tuple[str, ...]] = {
    "analyze stability": (
        "workbench analyze stability camp/runs/*.mcap",
        "workbench analyze stability run.mcap --json",
    ),
    "analyze peaks": (
        "workbench analyze peaks camp/runs/field-1.mcap --md",
        "workbench analyze peaks seeds/*.mcap --paper --plot table-vi.png",
    ),
    "analyze compare": (
        "workbench analyze compare twin.mcap tb/runs/turtlebot.mcap --vehicle turtlebot3-burger --window 5",
        "workbench analyze compare field1-sim.mcap camp/runs/field-1-rig.mcap --json",
    ),
    "analyze kinematics": ("workbench analyze kinematics camp/runs/field-1.mcap --wheel-radius 1",),
    "analyze vibration": (
        "workbench analyze vibration camp/runs/field-1.mcap wx/runs/field-wetexplorer.mcap --plot vib.png",
        "workbench analyze vibration wx/runs/field-wetexplorer.mcap --link-pitch 0.05 --json",
    ),
}


def cmd_analyze_stability(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.stability import stability_summary  # noqa: PLC0415

    out = [stability_summary(run, cfg) for run in args.runs]
    if args.json:
        print(to_json({"runs": [r.to_json() for r in out]}))
        return 0
    for r in out:
        logged, online = r.dse_max_logged, r.dse_max_online
        onboard = "" if online is None else f"; on-board (trailing window) {online:.3f}"
        judged = f" (the catalogue's dse_max: {r.dse_max_from})" if r.dse_max_from else ""
        print(
            f"{r.run}: offline DSE max {r.dse_max:.3f} ({r.info.slope_factor}; off {r.dse_off_max:.3f}, "
            f"literal {r.dse_literal_max:.3f}; {r.differentiator}) vs critical {r.dse_critical:.2f}; "
            f"logged (/stability) {'-' if logged is None else f'{logged:.3f}'}{onboard}{judged}; "
            f"slope {r.info.slope_deg:.1f} deg from {r.info.slope_source}"
        )
        events = ["limit", "start_s", "duration_s", "peak", "samples", "shorter_than_window"]
        print(table(list(r.events), events) if r.events else "  no limit crossed")
        print(
            "  window sensitivity: "
            + ", ".join(
                f"{x.window_s * 1e3:.0f} ms ({x.window_samples} samples): DSE max {x.dse_max:.3f}"
                for x in r.sensitivity
            )
        )
        for w in r.warnings:
            print(f"  WARNING: {w}")
    return 0


def cmd_analyze_peaks(args: argparse.Namespace, cfg: Config) -> int:
    from analysis import peaks as pk  # noqa: PLC0415

    if args.paper and args.csv:
        raise WorkbenchError("--paper has no CSV form: use --paper alone, with --md or with --json")
    if args.plot and Path(args.plot).suffix.lstrip(".").lower() not in pk.PLOT_FORMATS:
        raise WorkbenchError(f"--plot {args.plot}: name a .png, .svg or .pdf file")
    from analysis.frames import each_run  # noqa: PLC0415

    cols, passed = each_run(args.runs, lambda run: pk.peaks(run, cfg))
    for line in passed:
        print(f"WARNING: {line}", file=sys.stderr)
    cmp = pk.against_paper(cols, cfg)
    if args.json:
        print(to_json({"runs": cols, **({"paper": cmp} if args.paper else {})}))
    elif args.csv:
        print(pk.table_csv(cols))
    elif args.md:
        print(pk.paper_md(cmp) if args.paper else pk.table_md(cols))
    elif args.paper:
        print(table(pk.paper_rows(cmp)))
        if per := pk.experiment_rows(cmp):
            print(table(per))
        print(pk.paper_summary(cmp))
    else:
        rows = [{"indicator": label, **{c.name: c.values[label] for c in cols}} for label in cols[0].values]
        print(table(rows))
        print(f"axes: {cols[0].axes}")
    if not args.json:
        for c in cols:
            for w in c.warnings:
                print(f"WARNING: {c.name}: {w}", file=sys.stderr)
    if args.plot:
        print(f"figure: {pk.paper_plot(cols, cfg, args.plot)}", file=sys.stderr if args.json or args.md else sys.stdout)
    return 0


def cmd_analyze_vibration(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.frames import each_run  # noqa: PLC0415
    from analysis.vibration import spectrum, spectrum_plot, spectrum_rows  # noqa: PLC0415

    if args.link_pitch is not None and not args.link_pitch > 0:
        raise WorkbenchError(f"--link-pitch {args.link_pitch}: give the track's link pitch in metres, above 0")
    from analysis.peaks import PLOT_FORMATS  # noqa: PLC0415

    if args.plot and Path(args.plot).suffix.lstrip(".").lower() not in PLOT_FORMATS:
        raise WorkbenchError(f"--plot {args.plot}: name a .png, .svg or .pdf file")
    specs, passed = each_run(args.runs, lambda run: spectrum(run, cfg, args.link_pitch))
    for line in passed:
        print(f"WARNING: {line}", file=sys.stderr)
    if args.json:
        print(to_json({"runs": [{k: v for k, v in asdict(s).items() if k not in ("freqs_hz", "psd")} for s in specs]}))
    else:
        print(table(spectrum_rows(specs)))
        for s in specs:
            for w in s.warnings:
                print(f"WARNING: {Path(s.run).stem}: {w}", file=sys.stderr)
    if args.plot:
        print(f"figure: {spectrum_plot(specs, args.plot)}", file=sys.stderr if args.json else sys.stdout)
    return 0


def _compare_row(label: str, r: Comparison) -> dict[str, Any]:
    row: dict[str, Any] = {
        "": label,
        "speed ARE % (steady)": r.speed_are_pct,
        "heading max err deg": r.heading_max_error_deg,
        "yaw rate RMSE rad/s": r.yaw_rate_rmse_rad_s,
    }
    if r.windows is not None:
        wdw = r.windows
        row |= {
            f"{wdw.window_s:g} s windows": wdw.windows,
            "heading err median deg": wdw.heading_error_deg.median,
            "p90": wdw.heading_error_deg.p90,
            "speed ARE % median": wdw.speed_are_pct,
        }
    return row


def cmd_analyze_compare(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.twin import compare_twin  # noqa: PLC0415

    both = compare_twin(args.sim, args.field, cfg, window_s=args.window, strict=args.strict, radius=args.wheel_radius)
    if args.json:
        print(to_json(both.to_json()))
        return 0
    res = both.twin
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{res.label}: twin {res.sim} against {res.field}" + (f" ({res.linked})" if res.linked else ""))
    print(f"{res.alignment}; lag {res.lag_s:+.2f} s, overlap {res.overlap_s:.1f} s")
    src = res.speed_sources
    print(f"speed from {src.sim} (twin) and {src.field} (run); heading from {res.heading_sources.field}")
    rows = [_compare_row(label, r) for label, r in (("twin", res), ("nominal twin", both.nominal)) if r is not None]
    if res.paper_speed_are_pct is not None:
        rows.append(
            {
                "": "paper (Fig. 13)",
                "speed ARE % (steady)": res.paper_speed_are_pct,
                "heading max err deg": res.paper_heading_max_error_deg,
            }
        )
    print(table(rows))
    if both.nominal_note:
        print(both.nominal_note)
    print(table([{"channel": k, **asdict(v)} for k, v in res.channels.items()]))
    return 0


def cmd_analyze_kinematics(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.compare import kinematics_fit  # noqa: PLC0415

    fits = [kinematics_fit(run, cfg, args.wheel_radius) for run in args.runs]
    if args.json:
        print(to_json({"runs": [f.to_json() for f in fits]}))
        return 0
    for f in fits:
        ci = f"95% CI {f.ci95_m[0]:.3f}-{f.ci95_m[1]:.3f}" if f.ci95_m else "no finite 95% CI"
        icr = (
            f"ICR offset {f.icr_x_m:+.3f} m (95% CI {f.icr_x_ci95_m[0]:+.3f} to {f.icr_x_ci95_m[1]:+.3f})"
            if f.icr_x_m is not None and f.icr_x_ci95_m is not None
            else f"ICR offset not estimated ({f.icr_note})"
        )
        print(
            f"{f.run}: effective track width {f.effective_width_m:.3f} m ({ci}), "
            f"{f.effective_width_m / f.gauge_m:.2f} x gauge; paper D + 2b = {f.paper_width_m:.2f} m; "
            f"{f.samples} samples, R^2 {f.r2:.2f}, yaw rate from {f.yaw_rate_source}; {icr}"
        )
        for w in f.warnings:
            print(f"  warning: {w}")
    return 0


def _runs_or_campaigns(q: argparse.ArgumentParser) -> None:
    """The positional runs of an analysis that takes campaign folders too (``analysis.frames.each_run``)."""
    q.add_argument(
        "runs",
        nargs="+",
        metavar="RUN.mcap|CAMPAIGN",
        help="run files, or campaign folders (their runs); a URI of either is read from a checked copy in the cache",
    )


def register(sub: Any, parents: Parents) -> None:
    common = parents.plain()
    p = sub.add_parser("analyze", help="analyses of runs: stability (DSE, events) and Table VI peaks", parents=common)
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "stability", help="DSE per sample (both slope-factor modes) and limit crossings", parents=common
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="one or more run files (or their URIs)")
    json_flag(q)
    q.set_defaults(func=cmd_analyze_stability)

    q = psub.add_parser("peaks", help="the paper's Table VI for each run", parents=common)
    _runs_or_campaigns(q)
    fmt = q.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print JSON")
    fmt.add_argument("--md", action="store_true", help="a markdown table")
    fmt.add_argument("--csv", action="store_true", help="CSV, one column per run")
    q.add_argument(
        "--paper",
        action="store_true",
        help="the runs against the paper's Table VI instead of run by run: per indicator its three values, the "
        "within-25%% band, the runs' median [min-max] and how many runs are inside; then per experiment (a run is "
        "the experiment whose slope it has: 9, -7, -6 deg) each median against that experiment's own value, the "
        "runs with its sign, and the DSE trend (with --json: a 'paper' key; with --md: those tables)",
    )
    q.add_argument(
        "--plot",
        metavar="FILE.png",
        help="a figure of every run's peaks against Table VI's band, one panel each (.png, .svg or .pdf)",
    )
    q.set_defaults(func=cmd_analyze_peaks)

    q = psub.add_parser(
        "compare",
        help="a twin against a run (Fig. 13): speed, heading, yaw rate, attitude; open-loop windows",
        description="Compare a twin (best: one 'twin replay' made of the run) with the run. Speed comes from "
        "the ground truth each run has (/odom twist, wheel speeds through the radius, or GPS), never from "
        "commands. With --window the heading restarts from the run's at each window start.",
        parents=parents.simulating(),
    )
    q.add_argument("sim", metavar="TWIN.mcap", help="the twin (or any simulated run)")
    q.add_argument("field", metavar="RUN.mcap", help="the run it is checked against")
    q.add_argument(
        "--window",
        type=float,
        default=None,
        metavar="S",
        help="also score open-loop windows of S seconds: median and p90 of the end-of-window heading error, "
        "speed ARE per window",
    )
    q.add_argument(
        "--strict", action="store_true", help="refuse runs whose metadata do not link them (default: a warning)"
    )
    q.add_argument(
        "--wheel-radius",
        type=float,
        default=None,
        metavar="M",
        help="m per rad of /tracks/state (default: the drive wheel's)",
    )
    json_flag(q)
    q.set_defaults(func=cmd_analyze_compare)

    q = psub.add_parser(
        "kinematics", help="fit the effective track width from track speeds and yaw rate", parents=parents.simulating()
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="one or more run files")
    q.add_argument(
        "--wheel-radius",
        type=float,
        default=None,
        metavar="M",
        help="m per unit of /tracks/state velocity (1 for m/s logs)",
    )
    json_flag(q)
    q.set_defaults(func=cmd_analyze_kinematics)

    q = psub.add_parser(
        "vibration",
        help="the vertical acceleration's spectrum: RMS, strongest peaks, the link-passing frequency",
        description="The Welch spectrum (2 s segments) of each run's vertical specific force, its RMS around "
        "gravity, its five strongest peaks above 0.5 Hz, and speed / link pitch at the run's median moving "
        "speed (the speed from the best source the run has, as 'analyze compare' takes it).",
        parents=common,
    )
    _runs_or_campaigns(q)
    q.add_argument(
        "--link-pitch",
        type=float,
        default=None,
        metavar="M",
        help="the track's link pitch (default: for a simulated run its vehicle's sprocket pitch; a field log's must be given)",
    )
    q.add_argument("--plot", metavar="FILE.png", help="the spectra on one figure (.png, .svg or .pdf)")
    json_flag(q)
    q.set_defaults(func=cmd_analyze_vibration)
