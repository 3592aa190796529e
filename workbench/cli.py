"""The ``workbench`` command: parses arguments, calls the Python API, prints tables or JSON.

Expected failures (bad input, damaged files) are ``WorkbenchError``s: one line on stderr, exit
code 2, no traceback. Logic lives in the packages; this module only presents it.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from workbench import __version__
from workbench.core.config import Config, load_config
from workbench.core.errors import WorkbenchError
from workbench.core.files import write_text_atomic
from workbench.core.records import Limits, set_limits
from workbench.core.store import is_uri
from workbench.core.text import table, to_json


def _at_least(low: int) -> Any:
    """An argparse type: an integer >= ``low`` (argparse names the flag in its error)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def _range(text: str) -> float:
    t = text.strip().lower()
    if t in ("inf", "+inf", "none", "-"):
        return math.inf
    try:
        value = float(t)
    except ValueError as err:
        raise argparse.ArgumentTypeError(f"not a range in metres: {text!r} (use a number or 'inf')") from err
    if math.isnan(value) or value < 0:
        raise argparse.ArgumentTypeError(f"a range must be a non-negative number of metres, got {text!r}")
    return value


# ------------------------------------------------------------------------------- commands


def cmd_config_show(args: argparse.Namespace, cfg: Config) -> int:
    data = cfg.to_dict()
    if args.json:
        print(to_json(data))
        return 0

    def show(prefix: str, values: dict[str, Any]) -> None:
        print(f"[{prefix}]")
        nested = {k: v for k, v in values.items() if isinstance(v, dict)}
        for key, value in values.items():
            if key not in nested:
                print(
                    f"{key} = {to_json(value) if isinstance(value, list | tuple) else value}".replace("\n", "").replace(
                        "  ", ""
                    )
                )
        for key, value in nested.items():
            print()
            show(f"{prefix}.{key}", value)

    for section, values in data.items():
        show(section, values)
        print()
    return 0


def cmd_expert_classify(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.expert import classify  # noqa: PLC0415

    c = classify(args.ranges, cfg.expert.trigger_distance_m)
    row = c.row
    out = {
        "ranges_m": list(args.ranges),
        "trigger_distance_m": cfg.expert.trigger_distance_m,
        "group_mask": c.mask,
        "detecting": "".join("ABCDE"[i] for i in range(5) if c.mask >> i & 1),
        "condition": c.condition,
        "covered_by_rule": c.covered,
        "theta_m_deg": row.theta_m_deg if row else 0.0,
        "omega_l": row.omega_l if row else cfg.expert.omega_s,
        "omega_r": row.omega_r if row else cfg.expert.omega_s,
        "omega_o": row.omega_o if row else cfg.expert.omega_s,
    }
    if args.json:
        print(to_json(out))
        return 0
    if c.condition == 0:
        print(
            f"clear: no group within L_T = {cfg.expert.trigger_distance_m:g} m; keep course at omega_s = {cfg.expert.omega_s:g} rad/s"
        )
        return 0
    note = " (pattern not in Table I: mapped to the condition of its covering span)" if c.covered else ""
    print(f"condition {c.condition}: groups {out['detecting']} detect{note}")
    assert row is not None
    side = "left" if row.theta_m_deg > 0 else "right"
    print(
        f"theta_m = {row.theta_m_deg:+g} deg ({side}), "
        f"omega_L = {row.omega_l:g}, omega_R = {row.omega_r:g}, omega_O = {row.omega_o:g} rad/s"
    )
    return 0


def cmd_stability_limits(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.stability import limits_table  # noqa: PLC0415

    rows = limits_table(cfg.stability)
    if args.json:
        print(
            to_json(
                {"limits": rows, "dse_critical": cfg.stability.dse_critical, "slope_factor": cfg.stability.slope_factor}
            )
        )
        return 0
    print(table(rows, ["indicator", "limit", "unit", "weight", "source", "meaning"]))
    print(
        f"\nslope factor: {cfg.stability.slope_factor} (SPEC section 4); critical DSE = {cfg.stability.dse_critical:.4g}"
    )
    return 0


def cmd_doctor(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.doctor import doctor  # noqa: PLC0415

    rep = doctor(args.file)
    if args.json:
        print(to_json(rep.to_dict()))
    else:
        print(rep.verdict)
        if rep.topics:
            rows = [
                {
                    "topic": tp.topic,
                    "type": tp.msgtype,
                    "count": tp.count,
                    "rate_hz": tp.rate_hz,
                    "span_s": (tp.last_ns - tp.first_ns) / 1e9,
                    "gaps": tp.gaps,
                    "out_of_order": tp.out_of_order,
                }
                for tp in rep.topics
            ]
            print(table(rows))
        for w in rep.implausible:
            print(f"WARNING (implausible): {w}")
        for w in rep.warnings:
            print(f"warning: {w}")
        for p in rep.problems[1:]:
            print(f"problem: {p}")
        if rep.attachments or rep.metadata:
            print(f"attachments: {', '.join(rep.attachments) or '-'}; metadata: {', '.join(rep.metadata) or '-'}")
    return 0 if rep.ok else 1


def cmd_recover(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.doctor import recover  # noqa: PLC0415

    if Path(args.input).resolve() == Path(args.output).resolve():
        raise WorkbenchError(f"{args.output}: the output must not be the input file; choose another name")
    rep = recover(args.input, args.output)
    if args.json:
        print(to_json(rep.to_dict()))
        return 0
    rows = [
        {
            "topic": t,
            "saved": n,
            "lost": rep.lost.get(t, "unknown") if rep.lost.get(t) is not None else "unknown",
            "duplicates dropped": rep.duplicates.get(t, 0),
        }
        for t, n in rep.saved.items()
    ]
    print(f"recovered {rep.total_saved} messages from {rep.source} into {rep.output}")
    print(table(rows))
    if rep.skipped:
        print("skipped byte ranges: " + ", ".join(f"{a}..{b}" for a, b in rep.skipped))
    print(f"attachments kept: {', '.join(rep.attachments) or '-'}; metadata kept: {', '.join(rep.metadata) or '-'}")
    for note in rep.notes:
        print(f"note: {note}")
    return 0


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
    else:
        print(f"{row['run_id']}: {row['outcome']} -> {row['path']}")
        print(table([{k: row[k] for k in ("min_clearance_m", "dse_max", "time_s", "path_length_m")}]))
        print(
            "dse_max is the online DSE (the controller's, as logged on /stability); 'analyze stability' adds the offline one"
        )
    return 0


def cmd_sim_sweep(args: argparse.Namespace, cfg: Config) -> int:
    from sims.sweep import summary, sweep  # noqa: PLC0415

    if args.workers < 1:
        raise WorkbenchError(f"--workers must be at least 1, got {args.workers}")
    rows = sweep(
        args.preset,
        args.campaign,
        cfg,
        backend=args.backend,
        workers=args.workers,
        limit=args.limit,
        executor=args.executor,
        address=args.address,
    )
    lost = [r for r in rows if r["outcome"] == "failed"]
    rows = [r for r in rows if r["outcome"] != "failed"]
    skipped = sum(bool(r.get("skipped")) for r in rows)
    ok = sum(r["outcome"] == "success" for r in rows)
    if args.json:
        print(
            to_json(
                {
                    "campaign": str(args.campaign),
                    "runs": len(rows),
                    "skipped": skipped,
                    "success": ok,
                    "rows": rows,
                    "failed_tasks": lost,
                }
            )
        )
        return 1 if lost else 0
    print(
        f"\n{args.preset}: {len(rows)} runs ({skipped} already done), {ok} succeeded ({100 * ok / max(1, len(rows)):.1f}%)"
    )
    if rows:
        print(table(summary(rows)))
    for r in lost:
        print(f"task {r['run_id']} failed and was left out (run the sweep again to retry it): {r['error']}")
    for r in rows:
        if r.get("redone"):
            print(f"redone {r['run_id']}: its earlier file could not be trusted ({r['redone']})")
    failed = [r for r in rows if r["outcome"] != "success"]
    if failed:
        print("\nnot successful:")
        print(table(failed, ["run_id", "outcome", "min_clearance_m", "dse_max", "time_s"]))
    where = (
        f"{str(args.campaign).rstrip('/')}/catalog.parquet"
        if is_uri(args.campaign)
        else Path(args.campaign) / "catalog.parquet"
    )
    print(f"\ncatalogue: {where}")
    if is_uri(args.campaign):
        print(f"to analyse it here: workbench campaign pull {args.campaign} DIR")
    return 1 if lost else 0


def _topic_overrides(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        contract, sep, source = item.partition("=")
        if not sep or not contract.startswith("/") or not source:
            raise WorkbenchError(f"--topic {item!r}: use CONTRACT=SOURCE, e.g. --topic /imu=/imu/data_raw")
        out[contract] = source
    return out


def cmd_ingest(args: argparse.Namespace, cfg: Config) -> int:
    from ingest import testday  # noqa: PLC0415
    from ingest.report_text import json_rows, render  # noqa: PLC0415
    from ingest.runner import ingest  # noqa: PLC0415

    if not args.paths and not args.runs:
        raise WorkbenchError("give the files or folders to ingest (or --runs RUNS.toml)")
    if args.runs and args.dry_run:
        raise WorkbenchError("--dry-run proposes a runs file; --runs ingests one: give one of them")
    planned: list[Any] = []
    refused: list[tuple[str, str]] = []
    paths = list(args.paths)
    if args.runs:
        planned, paths = testday.load_runs(args.runs), []
    elif not args.one_run_per_file:
        planned, paths, refused, plans = testday.day_runs(paths)
        if args.dry_run:
            for pl in plans:
                out = pl.folder / "runs.toml"
                write_text_atomic(out, testday.runs_toml(pl))
                if not args.json:
                    print(testday.plan_text(pl))
                    print(f"wrote {out}: edit it, then 'workbench ingest {pl.folder} --runs {out} --campaign DIR'")
            if args.json:
                print(to_json({"plans": [pl.to_json() for pl in plans], "not_planned": paths}))
            elif not plans:
                print("nothing to plan: --dry-run plans folders without a manifest.toml")
            return 0
    elif args.dry_run:
        raise WorkbenchError("--dry-run plans the runs of a folder; it does not go with --one-run-per-file")
    if args.campaign is None:
        raise WorkbenchError("--campaign DIR is needed to ingest (only --dry-run goes without it)")
    rows = ingest(
        paths,
        args.campaign,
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
    if args.json:
        print(to_json({"campaign": str(args.campaign), "runs": json_rows(rows)}))
    else:
        print(render(rows))
    errors = [r for r in rows if r["status"] == "error"]
    if errors and not args.json:
        print(f"\n{len(errors)} of {len(rows)} runs could not be ingested", file=sys.stderr)
    return 1 if errors else 0


def cmd_analyze_stability(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.stability import summary  # noqa: PLC0415

    out = [summary(run, cfg) for run in args.runs]
    if args.json:
        print(to_json({"runs": out}))
        return 0
    for r in out:
        logged, online = r["dse_max_logged"], r["dse_max_online"]
        onboard = "" if online is None else f"; on-board (trailing window) {online:.3f}"
        judged = f" (the catalogue's dse_max: {r['dse_max_from']})" if r["dse_max_from"] else ""
        print(
            f"{r['run']}: offline DSE max {r['dse_max']:.3f} ({r['slope_factor']}; off {r['dse_off_max']:.3f}, "
            f"literal {r['dse_literal_max']:.3f}; {r['differentiator']}) vs critical {r['dse_critical']:.2f}; "
            f"logged (/stability) {'-' if logged is None else f'{logged:.3f}'}{onboard}{judged}; "
            f"slope {r['slope_deg']:.1f} deg from {r['slope_source']}"
        )
        print(
            table(r["events"], ["limit", "start_s", "duration_s", "peak", "samples", "shorter_than_window"])
            if r["events"]
            else "  no limit crossed"
        )
        print(
            "  window sensitivity: "
            + ", ".join(
                f"{x['window_s'] * 1e3:.0f} ms ({x['window_samples']} samples): DSE max {x['dse_max']:.3f}"
                for x in r["sensitivity"]
            )
        )
        for w in r["warnings"]:
            print(f"  WARNING: {w}")
    return 0


def cmd_analyze_peaks(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.peaks import (  # noqa: PLC0415
        PLOT_FORMATS,
        against_paper,
        paper_md,
        paper_plot,
        paper_rows,
        paper_summary,
        peaks,
        table_csv,
        table_md,
    )

    if args.paper and args.csv:
        raise WorkbenchError("--paper has no CSV form: use --paper alone, with --md or with --json")
    if args.plot and Path(args.plot).suffix.lstrip(".").lower() not in PLOT_FORMATS:
        raise WorkbenchError(f"--plot {args.plot}: name a .png, .svg or .pdf file")
    cols = [peaks(run, cfg) for run in args.runs]
    cmp = against_paper(cols, cfg)
    if args.json:
        print(to_json({"runs": cols, **({"paper": cmp} if args.paper else {})}))
    elif args.csv:
        print(table_csv(cols))
    elif args.md:
        print(paper_md(cmp) if args.paper else table_md(cols))
    elif args.paper:
        print(table(paper_rows(cmp)))
        print(paper_summary(cmp))
    else:
        rows = [
            {"indicator": label, **{Path(c["run"]).stem: c["values"][label] for c in cols}}
            for label in cols[0]["values"]
        ]
        print(table(rows))
        print(f"axes: {cols[0]['axes']}")
    if not args.json:
        for c in cols:
            for w in c["warnings"]:
                print(f"WARNING: {Path(c['run']).stem}: {w}", file=sys.stderr)
    if args.plot:
        print(f"figure: {paper_plot(cols, cfg, args.plot)}", file=sys.stderr if args.json or args.md else sys.stdout)
    return 0


def cmd_analyze_compare(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.twin import compare_twin  # noqa: PLC0415

    both = compare_twin(args.sim, args.field, cfg, window_s=args.window, strict=args.strict, radius=args.wheel_radius)
    if args.json:
        print(to_json(both))
        return 0
    res = both["twin"]
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(
        f"{res['label']}: twin {res['sim']} against {res['field']}" + (f" ({res['linked']})" if res["linked"] else "")
    )
    print(f"{res['alignment']}; lag {res['lag_s']:+.2f} s, overlap {res['overlap_s']:.1f} s")
    src = res["speed_sources"]
    print(f"speed from {src['sim']} (twin) and {src['field']} (run); heading from {res['heading_sources']['field']}")
    rows = []
    for label, r in (("twin", res), ("nominal twin", both["nominal"])):
        if r is None:
            continue
        row: dict[str, Any] = {
            "": label,
            "speed ARE % (steady)": r["speed_are_pct"],
            "heading max err deg": r["heading_max_error_deg"],
            "yaw rate RMSE rad/s": r["yaw_rate_rmse_rad_s"],
        }
        if "windows" in r:
            wdw = r["windows"]
            row |= {
                f"{wdw['window_s']:g} s windows": wdw["windows"],
                "heading err median deg": wdw["heading_error_deg"]["median"],
                "p90": wdw["heading_error_deg"]["p90"],
                "speed ARE % median": wdw["speed_are_pct"],
            }
        rows.append(row)
    if res["paper_speed_are_pct"] is not None:
        rows.append(
            {
                "": "paper (Fig. 13)",
                "speed ARE % (steady)": res["paper_speed_are_pct"],
                "heading max err deg": res["paper_heading_max_error_deg"],
            }
        )
    print(table(rows))
    if both["nominal_note"]:
        print(both["nominal_note"])
    print(table([{"channel": k, **v} for k, v in res["channels"].items()]))
    return 0


def cmd_analyze_kinematics(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.compare import kinematics_fit  # noqa: PLC0415

    rows = [kinematics_fit(run, cfg, args.wheel_radius) for run in args.runs]
    if args.json:
        print(to_json({"runs": rows}))
        return 0
    for r in rows:
        ci = f"95% CI {r['ci95_m'][0]:.3f}-{r['ci95_m'][1]:.3f}" if r["ci95_m"] else "no finite 95% CI"
        icr = (
            f"ICR offset {r['icr_x_m']:+.3f} m (95% CI {r['icr_x_ci95_m'][0]:+.3f} to {r['icr_x_ci95_m'][1]:+.3f})"
            if r["icr_x_m"] is not None
            else f"ICR offset not estimated ({r['icr_note']})"
        )
        print(
            f"{r['run']}: effective track width {r['effective_width_m']:.3f} m ({ci}), "
            f"{r['effective_width_m'] / r['gauge_m']:.2f} x gauge; paper D + 2b = {r['paper_width_m']:.2f} m; "
            f"{r['samples']} samples, R^2 {r['r2']:.2f}, yaw rate from {r['yaw_rate_source']}; {icr}"
        )
        for w in r["warnings"]:
            print(f"  warning: {w}")
    return 0


def cmd_twin_replay(args: argparse.Namespace, cfg: Config) -> int:
    from sims.twin import write_twin  # noqa: PLC0415

    if Path(args.out).resolve() == Path(args.run).resolve():
        raise WorkbenchError(f"--out {args.out}: the twin must not overwrite the run it replays")
    res = write_twin(args.run, cfg, args.out, args.backend)
    if args.json:
        print(to_json(res))
        return 0
    print(
        f"{res['twin']}: {res['backend']} twin of {res['replay_of']} ({res['vehicle']}), {res['duration_s']:.1f} s "
        f"driven by {res['commands_count']} commands from {res['commands']}"
    )
    print(f"compare it: workbench analyze compare {res['twin']} {args.run} --window 5")
    return 0


def cmd_twin_fit(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.files import write_text_atomic  # noqa: PLC0415
    from workbench.twin import fit, vehicle_toml  # noqa: PLC0415

    params = [p.strip() for p in args.params.split(",")] if args.params else None
    res = fit(args.runs, cfg, args.backend, params, args.train_fraction, args.window)
    fitted = res.pop("config")
    nominal = res.pop("nominal_config")
    use_fitted = res["fitted_better"] or args.force
    res["written"] = "fitted" if use_fitted else "nominal (the fit did not beat it; --force writes the fitted values)"
    write_text_atomic(args.out, vehicle_toml(fitted if use_fitted else nominal, res))
    res["out"] = str(args.out)
    if args.json:
        print(to_json(res))
        return 0
    for w in res["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    print(
        f"{res['backend']} twin of {res['vehicle']} fitted on the first {res['train_fraction']:.0%} of "
        f"{len(res['runs'])} run(s) ({res['fit']['residuals']} residuals, {res['fit']['evaluations']} evaluations)"
    )
    print(
        table(
            [
                {
                    "parameter": n,
                    "nominal": p["nominal"],
                    "fitted": p["value"],
                    "95% CI": f"{p['ci95'][0]:.4g} .. {p['ci95'][1]:.4g}" if p["ci95"] else "-",
                }
                for n, p in res["params"].items()
            ]
        )
    )
    rows = []
    for which in ("nominal", "fitted"):
        h = res["held_out"][which]
        rows.append(
            {
                "held out": which,
                "windows": h["windows"],
                "heading err median deg": h["heading_error_deg"]["median"],
                "p90": h["heading_error_deg"]["p90"],
                "speed ARE % median": h["speed_are_pct"],
                "speed ARE % p90": h["speed_are_p90_pct"],
                "yaw rate RMSE": h["yaw_rate_rmse_rad_s"],
            }
        )
    print(f"\nscored on the rest of each run in {res['window_s']:g} s windows:")
    print(table(rows))
    print(f"verdict: {'fitted twin better' if res['fitted_better'] else 'fitted twin NOT better'} ({res['verdict']})")
    print(
        f"\nwrote {args.out} ({res['written']}); replay with: workbench twin replay RUN.mcap --vehicle {args.out} "
        "--out TWIN.mcap"
    )
    return 0


def cmd_dataset_export(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.dataset import export, read_info  # noqa: PLC0415

    out = export(
        args.campaign,
        args.name,
        window=args.window,
        rate_hz=args.rate,
        seed=args.seed,
        fmt=args.format,
        progress=not args.json,
        extras=tuple(e for e in (args.extras or "").split(",") if e),
    )
    info = read_info(out)
    if args.json:
        print(to_json({"dataset": str(out), **{k: v for k, v in info.items() if k != "columns"}}))
        return 0
    print(
        f"data set {out}: {len(info['sources'])} simulated runs, window {info['window']} steps at {info['rate_hz']:g} Hz"
        + (f"; {len(info['not_used'])} field runs not used (no expert commands)" if info["not_used"] else "")
    )
    rows = [
        {
            "set": k,
            **{f"{s} runs": len(v["runs"][s]) for s in ("train", "val", "test")},
            **{f"{s} windows": v["windows"][s] for s in ("train", "val", "test")},
        }
        for k, v in info["sets"].items()
    ]
    print(table(rows))
    print(f"columns, units and files: {out / 'info.json'}; data card: {out / 'README.md'}")
    if "lerobot" in info["files"]:
        print(f"LeRobot v3.0 data set: {out / 'lerobot'}")
    return 0


def cmd_report(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.report import summary, write_report  # noqa: PLC0415

    out = summary(write_report(args.campaign, cfg, args.name))
    if args.json:
        print(to_json(out))
    else:
        print(f"wrote {out['report_md']} and {out['report_html']} ({len(out['figures'])} figures)")
    return 0


def _train_options(args: argparse.Namespace, **extra: Any) -> Any:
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


def _settings(text: str, flag: str) -> dict[str, str]:
    """``hidden=128,dropout=0.1`` -> ``{"hidden": "128", "dropout": "0.1"}``."""
    out: dict[str, str] = {}
    for part in (p.strip() for p in text.split(",")):
        key, sep, value = part.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise WorkbenchError(f"{flag} {text!r}: write KEY=VALUE[,KEY=VALUE...] (say hidden=128,dropout=0.1)")
        out[key.strip()] = value.strip()
    return out


def _model_sets(items: list[str]) -> dict[str, dict[str, str]]:
    """``--set attention_lstm:hidden=128,lr=0.002`` (repeatable) -> per-model settings."""
    out: dict[str, dict[str, str]] = {}
    for item in items:
        model, sep, rest = item.partition(":")
        if not sep or not model.strip():
            raise WorkbenchError(f"--set {item!r}: write MODEL:KEY=VALUE[,...] (say attention_lstm:hidden=128)")
        out.setdefault(model.strip(), {}).update(_settings(rest, "--set"))
    return out


def cmd_train(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.table_v import split_overrides  # noqa: PLC0415
    from workbench.model.train import train  # noqa: PLC0415

    opts = _train_options(args, slope_class=args.slope_class, seed=args.seed)
    if args.arch:
        opts = split_overrides(args.model, _settings(args.arch, "--arch"), opts)
    m = train(args.dataset, args.model, opts, out=args.out, config=cfg, progress=not args.json)
    if args.json:
        print(to_json(m))
        return 0
    print(
        f"{m['label']} on {m['slope_class']} ({m['train_windows']} training windows): "
        f"{m['epochs_run']} epochs (best {m['best_epoch']}), {m['train_seconds']:.1f} s"
    )
    print(table([{"split": s, **{k: m[s][k] for k in ("are_pct", "loss", "mae", "rmse")}} for s in ("val", "test")]))
    print(
        f"checkpoint {m['checkpoint']}" + (f", ONNX {m['onnx']}" if m["onnx"] else " (no onnx package: no ONNX export)")
    )
    return 0


def cmd_dagger(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.dagger import ROUND_TRAINING, DaggerOptions, dagger  # noqa: PLC0415

    topt = ROUND_TRAINING
    if args.batch is not None or args.epochs is not None or args.stride is not None or args.lr is not None:
        import dataclasses  # noqa: PLC0415

        topt = dataclasses.replace(
            topt,
            batch=args.batch or topt.batch,
            lr=args.lr or topt.lr,
            epochs=args.epochs or topt.epochs,
            stride=args.stride or topt.stride,
        )
    if args.arch:
        from workbench.model.table_v import split_overrides  # noqa: PLC0415

        topt = split_overrides(args.model, _settings(args.arch, "--arch"), topt)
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
        train=dataclasses_replace_threads(topt, args.threads),
        first_epochs=args.first_epochs,
        init=args.init,
    )
    m = dagger(args.dataset, args.model, args.out, opts, cfg, args.slope_class, progress=not args.json)
    if args.json:
        print(
            to_json(
                {k: v for k, v in m.items() if k != "rounds"}
                | {"rounds": [{k: v for k, v in r.items() if k != "history"} for r in m["rounds"]]}
            )
        )
        return 0
    rows = [
        {
            "round": r["round"],
            "beta": r["beta"],
            "episodes": r["episodes"],
            "train windows": r["train_windows"],
            "val loss": r["val"]["loss"],
            "select success": f"{r['select']['successes']}/{r['select']['runs']}" if r["select"] else "-",
            "rollout s": r["rollout_seconds"],
            "train s": r["train_seconds"],
        }
        for r in m["rounds"]
    ]
    print(table(rows))
    print(
        f"model: {m['checkpoint']} (round {m['chosen_round']}, the best on the selection scenarios; "
        f"every round under {args.out}/round-N, metrics.json lists them)"
    )
    return 0


def dataclasses_replace_threads(opts: Any, threads: int) -> Any:
    import dataclasses  # noqa: PLC0415

    return dataclasses.replace(opts, threads=threads)


def cmd_evaluate_table_v(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model import table_v  # noqa: PLC0415

    models = tuple(args.models.split(",")) if args.models else tuple(table_v.SPECS)
    classes = tuple(args.classes.split(","))
    res = table_v.evaluate(
        args.dataset,
        seeds=args.seeds,
        models=models,
        classes=classes,
        opts=_train_options(args),
        workers=args.workers,
        out=args.out,
        progress=not args.json,
        executor=args.executor,
        address=args.address,
        overrides=_model_sets(args.set),
    )
    if args.json:
        print(to_json({k: v for k, v in res.items() if k not in ("per_run_are", "run_slope_deg")}))
        return 0
    print(Path(res["markdown"]).read_text().split("![")[0].rstrip())
    print(
        f"\n{len(res['fits'])} fits in {res['wall_s']:.0f} s; wrote {res['markdown']} and {len(res['figures'])} figures"
    )
    return 0


def cmd_tune(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.tune import parse_grid, tune  # noqa: PLC0415

    res = tune(
        args.dataset,
        args.model,
        parse_grid(args.grid),
        opts=_train_options(args, slope_class=args.slope_class, seed=args.seed),
        workers=args.workers,
        out=args.out,
        progress=not args.json,
        executor=args.executor,
        address=args.address,
    )
    if args.json:
        print(to_json(res))
        return 0
    print(Path(res["folder"], "tune.md").read_text().rstrip())
    print(f"\n{len(res['trials'])} trials in {res['wall_s']:.0f} s; wrote {res['folder']}/tune.md and tune.json")
    return 0


def cmd_campaign_pull(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.core.catalog import pull  # noqa: PLC0415

    if is_uri(args.dest):
        raise WorkbenchError(f"{args.dest}: pull into a local folder (the source is the URI)")
    res = pull(args.uri, args.dest, progress=not args.json)
    if args.json:
        print(to_json(res))
    else:
        print(
            f"{res['uri']} -> {res['dest']}: {res['copied']} runs copied ({res['bytes'] / 1e6:.1f} MB), "
            f"{res['kept']} already there"
        )
        for p in res["problems"]:
            print(f"not copied: {p['run_id']}: {p['reason']}")
    return 1 if res["problems"] else 0


def cmd_evaluate_dataset(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.train import score  # noqa: PLC0415

    res = score(args.model, args.dataset, args.split)
    if args.json:
        print(to_json(res))
        return 0
    print(f"{res['model']} on {res['dataset']} ({res['slope_class']}, {res['split']}: {res['windows']} windows)")
    print(table([{k: res[k] for k in ("are_pct", "loss", "mae", "rmse")}]))
    return 0


def cmd_evaluate_closed_loop(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model import closed_loop  # noqa: PLC0415

    if args.again and not args.test:
        raise WorkbenchError("--again only goes with --test (a second look at the test set)")
    if args.test and args.seed_base != closed_loop.SELECTION_SEED_BASE:
        raise WorkbenchError("--test has its own seeds; leave out --seed-base")
    from sims.scenario import preset_size  # noqa: PLC0415

    runs = args.runs if args.runs is not None else (preset_size(args.preset) if args.test else 100)
    res = closed_loop.evaluate(
        args.model,
        preset=args.preset,
        runs=runs,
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
    which = f"the {res['scenes']} set" if res["scenes"] != "other" else "other scenes"
    print(
        f"{res['runs']} scenarios of {res['preset']} ({res['backend']}), {which}: seeds {res['seed_base']}+index, "
        "model vs expert"
    )
    if "test_set" in res:
        ts = res["test_set"]
        print(f"test set use {ts['use']} of this model" + (" (a second look, --again)" if ts["again"] else ""))
    print(closed_loop.markdown(res))
    return 0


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


def cmd_live(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.live.sessions_cli import live_main  # noqa: PLC0415

    return live_main(args, cfg)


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


# ------------------------------------------------------------------------------- parser

# One examples block per command, shown at the end of its --help.
EXAMPLES: dict[str, tuple[str, ...]] = {
    "config show": ("workbench config show", "workbench --config my.toml config show --json"),
    "expert classify": (
        "workbench expert classify 0.4 inf inf inf inf",
        "workbench expert classify 0.5 0.6 inf 2 inf --json",
    ),
    "stability limits": ("workbench stability limits",),
    "doctor": ("workbench doctor camp/runs/run-00004.mcap", "workbench doctor field.mcap --json"),
    "recover": ("workbench recover cut.mcap saved.mcap",),
    "sim run": (
        "workbench sim run --condition 4 --slope-kind uphill --slope 9 --out run.mcap",
        "workbench sim run --preset paper-500 --seed 17 --backend kinematic --out run17.mcap",
        "workbench sim run --preset field-1 --out field1-sim.mcap",
    ),
    "sim sweep": (
        "workbench sim sweep --preset paper-500 --campaign camp --limit 20 --backend kinematic",
        "workbench sim sweep --preset paper-500 --campaign camp --workers 2   # resumes where it stopped",
        "workbench sim sweep --preset paper-500 --campaign s3://bucket/camp --executor ray --address HEAD:6379",
    ),
    "ingest": (
        "workbench ingest sample_logs/field-1 --campaign camp",
        "workbench ingest flight.ulg --campaign camp --topic /imu=sensor_combined",
        "workbench ingest logs/*.csv --campaign camp --mapping rig.toml --json",
    ),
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
    "twin replay": (
        "workbench twin replay tb/runs/turtlebot.mcap --vehicle turtlebot3-burger --out twin.mcap",
        "workbench twin replay camp/runs/field-1-rig.mcap --backend physics --out rig-twin.mcap",
    ),
    "twin fit": (
        "workbench twin fit tb/runs/turtlebot.mcap --vehicle turtlebot3-burger --out tb-fitted.toml",
        "workbench twin fit camp/runs/field-1-rig.mcap --backend physics --params shear_modulus_m --out rig.toml --json",
    ),
    "analyze kinematics": ("workbench analyze kinematics camp/runs/field-1.mcap --wheel-radius 1",),
    "dataset export": (
        "workbench dataset export --campaign camp --name v1",
        "workbench dataset export --campaign camp --name v1 --window 10 --rate 20 --format lerobot",
        "workbench dataset export --campaign camp --name w40x --window 40 --extras since_echo_s,turned_since_echo_rad",
    ),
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
    "campaign pull": ("workbench campaign pull file:///mnt/shared/camp camp",),
    "evaluate table-v": ("workbench evaluate table-v --dataset camp/datasets/v1 --seeds 3 --workers 2",),
    "evaluate dataset": (
        "workbench evaluate dataset --model camp/models/v1-pooled-ridge-s0 --dataset camp/datasets/v1",
    ),
    "evaluate closed-loop": (
        "workbench evaluate closed-loop --model camp/models/v1-pooled-ridge-s0 --preset paper-500 --runs 50",
    ),
    "view": (
        "workbench view camp/runs/run-00004.mcap",
        "workbench view field1-sim.mcap --compare camp/runs/field-1.mcap --save overlay.rrd",
        "workbench view --campaign camp --filter \"condition = 4 AND outcome <> 'success'\"",
        "workbench view camp/runs/run-00004.mcap --serve-web --port 9090",
    ),
    "report": ("workbench report --campaign camp",),
    "live": (
        "workbench live --source mavlink:udp:0.0.0.0:14550 --out rover.mcap --view spawn",
        "workbench live --source witmotion:/dev/ttyUSB0:115200 --out imu.mcap",
        "workbench live --source sim:field-1 --out sim.mcap --view serve --duration 30",
    ),
    "export ros2-package": ("workbench export ros2-package --out ~/ros2_ws/src",),
    "export foxglove-layout": ("workbench export foxglove-layout --out workbench-layout.json",),
    "demo": ("workbench demo --quick", "workbench demo --out demo_out"),
}


class _Parser(argparse.ArgumentParser):
    """argparse, with a usage error on one line that says where the help is."""

    def error(self, message: str) -> Any:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


class _Help(argparse.HelpFormatter):
    """Wraps descriptions as argparse does, keeps an examples block line by line."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if text.startswith("examples:"):
            return "".join(indent + line + "\n" for line in text.splitlines()).rstrip("\n")
        return super()._fill_text(text, width, indent)


def _add_examples(parser: argparse.ArgumentParser, path: str = "") -> None:
    """Give every command its examples block (and keep the line breaks of descriptions)."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                key = f"{path} {name}".strip()
                if key in EXAMPLES:
                    sub.formatter_class = _Help
                    sub.epilog = "examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES[key])
                _add_examples(sub, key)


def build_parser() -> argparse.ArgumentParser:
    # --config is accepted before or after the command; the sub-parsers must not reset it.
    common = _Parser(add_help=False)
    common.add_argument(
        "--config", metavar="FILE", default=argparse.SUPPRESS, help="TOML file overriding the paper's values"
    )
    # --vehicle on the commands that simulate or fit (applied before --config)
    vehicle = _Parser(add_help=False)
    vehicle.add_argument(
        "--vehicle",
        metavar="NAME|FILE",
        default=None,
        help="the vehicle: a shipped description (paper-tracked, the default; turtlebot3-burger) or a TOML file "
        "such as one 'twin fit' wrote",
    )
    parser = _Parser(
        prog="workbench",
        description="Tracked-vehicle stability workbench: simulate, log, check and analyse stable obstacle avoidance.",
        epilog="Every command takes --config FILE; 'workbench COMMAND --help' explains each one.",
    )
    parser.add_argument(
        "--config", metavar="FILE", default=None, help="TOML file overriding the paper's values (see 'config show')"
    )
    parser.add_argument("--version", action="version", version=f"workbench {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("config", help="the effective configuration", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser("show", help="print every value in force (paper defaults plus --config)", parents=[common])
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_config_show)

    p = sub.add_parser("expert", help="the expert controller of Table I", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "classify",
        help="classify five fused group ranges into a Table I condition",
        description="Classify five group ranges A..E (metres, 'inf' for no echo) into condition 0..15.",
        parents=[common],
    )
    q.add_argument("ranges", nargs=5, type=_range, metavar="R", help="ranges of groups A B C D E in metres")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_expert_classify)

    p = sub.add_parser("stability", help="the stability index (Eq. 5, Table II)", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser("limits", help="print the Table II limits and the critical DSE", parents=[common])
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_stability_limits)

    p = sub.add_parser("doctor", help="validate an MCAP file (exit 0 only when sound)", parents=[common])
    p.add_argument("file", metavar="FILE.mcap", help="the MCAP file to check")
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("recover", help="salvage a truncated or corrupt MCAP file into a new one", parents=[common])
    p.add_argument("input", metavar="IN", help="the damaged MCAP file (read only)")
    p.add_argument("output", metavar="OUT", help="where the recovered MCAP goes (must differ from IN)")
    p.add_argument("--json", action="store_true", help="print the recovery report as JSON")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("sim", help="simulate closed-loop runs", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "run",
        help="one closed-loop run to an MCAP file",
        description="One closed-loop run of the expert: a preset, or a scripted encounter of a Table I condition.",
        parents=[common, vehicle],
    )
    q.add_argument(
        "--backend", default="physics", choices=["physics", "kinematic"], help="run backend (default: physics)"
    )
    q.add_argument(
        "--preset",
        metavar="NAME",
        help="a named scenario: paper-500 (--seed picks run 0..499), hard-300 (--seed picks run 0..299), field-1, field-2, field-3",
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
    q.add_argument("--seed", type=_at_least(0), default=0, metavar="S", help="randomisation seed (>= 0)")
    q.add_argument("--out", required=True, metavar="FILE.mcap", help="the run file to write")
    q.add_argument("--json", action="store_true", help="print the outcome as JSON")
    q.set_defaults(func=cmd_sim_run)
    q = psub.add_parser(
        "sweep",
        help="run a preset's runs into a campaign (resumable)",
        description="Run every run of a preset into DIR/runs/*.mcap and DIR/catalog.parquet; finished runs are skipped.",
        parents=[common, vehicle],
    )
    q.add_argument("--preset", required=True, metavar="NAME", help="paper-500, hard-300, field-1, field-2 or field-3")
    q.add_argument(
        "--campaign",
        required=True,
        metavar="DIR|URI",
        help="campaign folder (created if missing), or a URI every node reaches (file:///mnt/shared/camp, "
        "s3://bucket/camp): the workers write the runs there, the driver the catalogue",
    )
    q.add_argument(
        "--backend",
        default="physics",
        choices=["physics", "kinematic"],
        help="physics (pybullet, default) or kinematic (fast, no soil forces)",
    )
    q.add_argument(
        "--workers",
        type=_at_least(1),
        default=os.cpu_count() or 1,
        metavar="N",
        help="parallel workers (default: all cores)",
    )
    q.add_argument("--limit", type=_at_least(1), default=None, metavar="N", help="only the first N runs")
    q.add_argument(
        "--executor", default="local", choices=["local", "ray"], help="process pool (default) or a Ray cluster"
    )
    q.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    q.add_argument("--json", action="store_true", help="print the rows as JSON")
    q.set_defaults(func=cmd_sim_sweep)

    p = sub.add_parser(
        "ingest",
        help="field logs (CSV, ROS bags, ULog, DataFlash, WitMotion, .mat) into contract MCAP",
        description="Ingest files or folders into DIR/runs/*.mcap with an integrity report per source. "
        "A folder with a manifest.toml is one run of several files. A folder without one is a test day: "
        "split recordings are joined, files grouped into runs by the motion they share, their clocks "
        "aligned (--dry-run shows the plan and writes it as FOLDER/runs.toml; --runs FILE takes it back).",
        parents=[common],
    )
    p.add_argument("paths", nargs="*", metavar="PATH", help="files or folders")
    p.add_argument("--campaign", metavar="DIR", help="campaign folder the runs go into (not needed with --dry-run)")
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
    p.add_argument("--workers", type=_at_least(1), default=1, metavar="N", help="runs ingested in parallel (default 1)")
    p.add_argument(
        "--executor", default="local", choices=["local", "ray"], help="process pool (default) or a Ray cluster"
    )
    p.add_argument(
        "--address",
        default=None,
        help="Ray cluster address to join (default: start a local Ray); sources travel as bytes",
    )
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
    p.add_argument(
        "--json", action="store_true", help="the whole report per run: counts, mounting, choices, notes, warnings"
    )
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("analyze", help="analyses of runs: stability (DSE, events) and Table VI peaks", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "stability", help="DSE per sample (both slope-factor modes) and limit crossings", parents=[common]
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="one or more run files")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_analyze_stability)
    q = psub.add_parser("peaks", help="the paper's Table VI for each run", parents=[common])
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="one or more run files")
    fmt = q.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print JSON")
    fmt.add_argument("--md", action="store_true", help="a markdown table")
    fmt.add_argument("--csv", action="store_true", help="CSV, one column per run")
    q.add_argument(
        "--paper",
        action="store_true",
        help="the runs against the paper's Table VI instead of run by run: per indicator its three values, the within-25%% band, the runs' "
        "median [min-max] and how many runs are inside (with --json: a 'paper' key; with --md: that table)",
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
        parents=[common, vehicle],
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
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_analyze_compare)
    q = psub.add_parser(
        "kinematics", help="fit the effective track width from track speeds and yaw rate", parents=[common, vehicle]
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="one or more run files")
    q.add_argument(
        "--wheel-radius",
        type=float,
        default=None,
        metavar="M",
        help="m per unit of /tracks/state velocity (1 for m/s logs)",
    )
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_analyze_kinematics)

    p = sub.add_parser("twin", help="the twin of a logged run: replay its commands, fit it to logs", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "replay",
        help="drive the simulator with a run's recorded commands; write the twin's MCAP",
        description="Replay /tracks/cmd (or /cmd_vel) of RUN.mcap from its first state, on its own clock, "
        "commands held between samples; the twin's metadata names the run it replays.",
        parents=[common, vehicle],
    )
    q.add_argument("run", metavar="RUN.mcap", help="a run with recorded commands")
    q.add_argument(
        "--backend",
        default="kinematic",
        choices=("kinematic", "physics"),
        help="kinematic (any vehicle; the actuator model of [drive]) or physics (tracked vehicles on soil)",
    )
    q.add_argument("--out", required=True, metavar="TWIN.mcap", help="where the twin goes")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_twin_replay)
    q = psub.add_parser(
        "fit",
        help="identify the twin's parameters on the first part of runs, score it on the rest",
        description="Least-squares fit (scipy) of the twin's yaw rate and centre speed to the runs' on their "
        "first --train-fraction; 95%% intervals; nominal and fitted twins scored on the rest in windows. "
        "Writes a vehicle description that --vehicle reads.",
        parents=[common, vehicle],
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap", help="runs with recorded commands")
    q.add_argument(
        "--backend",
        default="kinematic",
        choices=("kinematic", "physics"),
        help="kinematic (default; fits the actuator model) or physics (fits soil values)",
    )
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
        help="write the fitted values even when the fitted twin is not better than the nominal one on the held-out windows",
    )
    q.add_argument(
        "--train-fraction", type=float, default=0.6, metavar="F", help="fit on the first F of each run (default 0.6)"
    )
    q.add_argument("--window", type=float, default=5.0, metavar="S", help="held-out windows of S s (default 5)")
    q.add_argument("--out", required=True, metavar="FITTED.toml", help="the fitted vehicle description")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_twin_fit)

    p = sub.add_parser("dataset", help="training data sets from a campaign", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "export", help="windows of the 12 features and the expert's track speeds, split by run", parents=[common]
    )
    q.add_argument("--campaign", required=True, metavar="DIR", help="a campaign with simulated runs")
    q.add_argument("--name", required=True, help="the data set's folder name under CAMPAIGN/datasets/")
    q.add_argument("--window", type=_at_least(1), default=10, metavar="T", help="steps per window (default 10)")
    q.add_argument("--rate", type=float, default=20.0, metavar="HZ", help="control grid rate (default 20 Hz)")
    q.add_argument("--seed", type=_at_least(0), default=0, help="seed of the train/val/test split (default 0)")
    q.add_argument(
        "--extras",
        metavar="NAME,...",
        help="inputs beyond the paper's 12: since_echo_s (time since a group last read within L_T) and "
        "turned_since_echo_rad (heading change since then), the history Algorithm I acts on (default: none)",
    )
    q.add_argument(
        "--format",
        default="native",
        choices=("native", "lerobot"),
        help="native (parquet, info.json, episodes.parquet, data card; default), or lerobot: the same plus a "
        "LeRobot v3.0 data set in DIR/lerobot/",
    )
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_dataset_export)

    def cluster_args(q: argparse.ArgumentParser) -> None:
        q.add_argument(
            "--executor", default="local", choices=("local", "ray"), help="process pool (default) or a Ray cluster"
        )
        q.add_argument("--address", default=None, help="Ray cluster address to join (default: start a local Ray)")

    def viewer_args(q: argparse.ArgumentParser, bind_when: str, when: str) -> None:
        """--bind, --port and --grpc-port of a served web viewer (viz/serve.py's defaults)."""
        q.add_argument(
            "--bind",
            default="127.0.0.1",
            metavar="ADDR",
            help=f"{bind_when}: address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)",
        )
        q.add_argument("--port", type=int, default=9090, metavar="N", help=f"{when}: web viewer port (default 9090)")
        q.add_argument(
            "--grpc-port",
            type=int,
            default=9876,
            metavar="N",
            help=f"{when}: port of the data server the viewer reads (default 9876)",
        )

    def training_args(q: argparse.ArgumentParser) -> None:
        q.add_argument("--epochs", type=_at_least(1), default=2000, metavar="N", help="at most N epochs (paper: 2000)")
        q.add_argument("--lr", type=float, default=0.005, help="Adam's initial learning rate (paper: 0.005)")
        q.add_argument("--batch", type=_at_least(1), default=20, help="batch size (paper: 20)")
        q.add_argument(
            "--patience",
            type=_at_least(1),
            default=20,
            metavar="N",
            help="stop after N epochs without a better validation loss",
        )
        q.add_argument(
            "--stride",
            type=_at_least(1),
            default=1,
            metavar="K",
            help="an epoch visits every K-th training window (default 1: all)",
        )
        q.add_argument("--threads", type=_at_least(1), default=1, help="torch threads per fit (default 1)")

    p = sub.add_parser("train", help="train one model on a data set (checkpoint, ONNX, metrics.json)", parents=[common])
    p.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")
    p.add_argument("--model", required=True, help="attention_lstm, gru, lstm, lstm_cnn, rnn, bp, ridge or lookup")
    p.add_argument("--slope-class", default="pooled", choices=("updown", "cross", "pooled"), help="default pooled")
    p.add_argument("--seed", type=_at_least(0), default=0, help="seed of the weights and the batch order (default 0)")
    p.add_argument(
        "--out", default=None, metavar="DIR", help="default: CAMPAIGN/models/<dataset>-<class>-<model>-s<seed>"
    )
    training_args(p)
    p.add_argument(
        "--arch",
        default=None,
        metavar="K=V,...",
        help="the model's settings, say hidden=128,dropout=0.1 (see 'workbench tune')",
    )
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "tune",
        help="choose a network's settings on the validation runs (a grid, one fit per combination)",
        description="Trains MODEL once for every combination of the --grid values (model settings such as "
        "hidden, attention, dropout, layers; training options such as lr, batch, patience) and ranks them by "
        "validation ARE. The test runs play no part: every trial's test scores are dropped. The winner is printed as a --set for "
        "'evaluate table-v'.",
        parents=[common],
    )
    p.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")
    p.add_argument("--model", required=True, help="a network: attention_lstm, gru, lstm, lstm_cnn, rnn or bp")
    p.add_argument(
        "--grid",
        action="append",
        required=True,
        metavar="KEY=V1,V2",
        help="values to try for one setting (repeat for more settings)",
    )
    p.add_argument("--slope-class", default="pooled", choices=("updown", "cross", "pooled"), help="default pooled")
    p.add_argument("--seed", type=_at_least(0), default=0, help="seed of every trial (default 0)")
    p.add_argument("--workers", type=_at_least(1), default=2, help="trials in parallel (default 2)")
    p.add_argument("--out", default=None, metavar="DIR", help="default: CAMPAIGN/models/tune-<dataset>-<class>-<model>")
    training_args(p)
    cluster_args(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_tune)

    p = sub.add_parser(
        "dagger",
        help="DAgger (or DART) in the simulator: the model drives, the expert labels, retrain",
        description="Round 0 trains on the data set; each later round lets the current model drive (mixed with "
        "the expert by a decaying beta) on fresh seeds, labels every control step with the expert's command, "
        "adds the windows and retrains from the last weights. Every round is kept under OUT/round-N; run the same "
        "command again to resume an interrupted run.",
        parents=[common, vehicle],
    )
    p.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")
    p.add_argument("--model", required=True, help="a network: attention_lstm, gru, lstm, lstm_cnn, rnn or bp")
    p.add_argument("--preset", default="paper-500", help="where the rollouts drive (default paper-500; hard-300)")
    p.add_argument("--rounds", type=_at_least(1), default=3, metavar="R", help="rounds after round 0 (default 3)")
    p.add_argument("--episodes", type=_at_least(1), default=100, metavar="N", help="rollouts per round (default 100)")
    p.add_argument("--beta", type=float, default=0.5, help="the expert's share in round 1 (default 0.5)")
    p.add_argument("--beta-decay", type=float, default=0.5, help="beta is multiplied by this each round (default 0.5)")
    p.add_argument(
        "--mode", default="dagger", choices=("dagger", "dart"), help="dagger (default) or dart (noisy expert rollouts)"
    )
    p.add_argument("--noise", type=float, default=0.5, metavar="RAD_S", help="DART: command noise, rad/s (default 0.5)")
    p.add_argument(
        "--select", type=_at_least(0), default=40, metavar="N", help="closed-loop scenarios scored each round"
    )
    p.add_argument("--slope-class", default="pooled", choices=("updown", "cross", "pooled"), help="default pooled")
    p.add_argument("--backend", default="physics", choices=("physics", "kinematic"), help="default physics")
    p.add_argument("--workers", type=_at_least(1), default=2, help="rollouts in parallel (default 2)")
    p.add_argument("--threads", type=_at_least(1), default=2, help="torch threads for training (default 2)")
    p.add_argument("--batch", type=_at_least(1), default=None, help="training batch (default 256)")
    p.add_argument("--lr", type=float, default=None, help="Adam's learning rate (default 0.005, the paper's)")
    p.add_argument("--epochs", type=_at_least(1), default=None, help="at most N epochs per round (default 40)")
    p.add_argument(
        "--first-epochs", type=_at_least(1), default=60, metavar="N", help="at most N epochs in round 0 (default 60)"
    )
    p.add_argument(
        "--init",
        default=None,
        metavar="CKPT",
        help="round 0 is this checkpoint (same network trained on --dataset) instead of a new training",
    )
    p.add_argument("--stride", type=_at_least(1), default=None, help="an epoch visits every K-th window (default 4)")
    p.add_argument(
        "--arch", default=None, metavar="K=V,...", help="the network's settings, say hidden=128 (see 'workbench tune')"
    )
    p.add_argument("--seed", type=_at_least(0), default=0, help="seed of the weights and the mixing (default 0)")
    p.add_argument("--out", required=True, metavar="MODELDIR", help="where the rounds and the final model go")
    cluster_args(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_dagger)

    p = sub.add_parser(
        "evaluate", help="Table V comparison and closed-loop evaluation of learned models", parents=[common]
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser("table-v", help="every model on the same splits and seeds, per slope class", parents=[common])
    q.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")
    q.add_argument("--seeds", type=_at_least(1), default=3, metavar="N", help="seeds 0..N-1 per model (default 3)")
    q.add_argument("--models", default=None, help="comma-separated subset (default: all eight)")
    q.add_argument("--classes", default="updown,cross", help="slope classes (default updown,cross, as the paper)")
    q.add_argument("--workers", type=_at_least(1), default=2, help="fits in parallel, one thread each (default 2)")
    q.add_argument("--out", default=None, metavar="DIR", help="default: CAMPAIGN/reports/table-v-<dataset>")
    training_args(q)
    q.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODEL:K=V,...",
        help="one model's own settings and training options, say attention_lstm:hidden=128,lr=0.002 "
        "(the printout of 'workbench tune'); repeatable",
    )
    cluster_args(q)
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_evaluate_table_v)
    q = psub.add_parser("dataset", help="score a trained checkpoint on a data set's split", parents=[common])
    q.add_argument("--model", required=True, metavar="CKPT", help="model.pt (or its folder)")
    q.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")
    q.add_argument("--split", default="test", choices=("train", "val", "test"), help="default test")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_evaluate_dataset)
    q = psub.add_parser(
        "closed-loop",
        help="a checkpoint drives the simulator; the expert drives the same seeds",
        parents=[common, vehicle],
    )
    q.add_argument("--model", required=True, metavar="CKPT", help="model.pt (or its folder) from 'workbench train'")
    q.add_argument("--preset", required=True, help="paper-500, hard-300, field-1, field-2 or field-3")
    q.add_argument(
        "--runs",
        type=_at_least(1),
        default=None,
        metavar="N",
        help="scenarios to drive (default 100; with --test every scene of the test set)",
    )
    q.add_argument(
        "--seed-base",
        type=_at_least(0),
        default=100_000,
        help="scenario i gets seed BASE+i (default 100000: the selection set, where choices are made)",
    )
    q.add_argument(
        "--test",
        action="store_true",
        help="the test set instead: every scene of paper-500 (seeds 500000+) or hard-300 (600000+), "
        "once per model (recorded in the model's folder, test-set.json)",
    )
    q.add_argument("--again", action="store_true", help="with --test: score a model the test set has seen (stated)")
    q.add_argument(
        "--backend", default="physics", choices=("physics", "kinematic"), help="simulator backend (default physics)"
    )
    q.add_argument("--workers", type=_at_least(1), default=2, help="scenarios in parallel (default 2)")
    cluster_args(q)
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_evaluate_closed_loop)

    p = sub.add_parser(
        "view",
        help="a rerun recording of a run, a run over its twin (--compare), or a campaign",
        parents=[common],
        description="Build a rerun recording (3D scene, sonar, attitude/DSE/track plots, expert phase) with its "
        "default blueprint. By default it is saved to CAMPAIGN/recordings/<run>.rrd; --spawn opens a viewer, "
        "--serve-web serves it to a browser.",
    )
    p.add_argument("run", nargs="?", metavar="RUN.mcap", help="the run to show (or give --campaign)")
    p.add_argument(
        "--compare", metavar="OTHER.mcap", help="lay a second run over the first, aligned as 'analyze compare' aligns"
    )
    p.add_argument("--campaign", metavar="DIR", help="every run of a campaign in one recording, one subtree per run")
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
    viewer_args(p, "with --serve-web", "with --serve-web")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser(
        "live",
        help="log a running vehicle (MAVLink, a serial IMU) or the simulator to MCAP, with the DSE alarm online",
        description="Record a live source into RUN.mcap as it arrives (a chunk at least every second; SIGKILL "
        "leaves RUN.mcap.part for 'workbench recover'), compute the DSE on every IMU sample, raise "
        "/stability/alarm at 80%% and 100%% of critical, and show it in rerun or Foxglove.",
        parents=[common, vehicle],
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
    viewer_args(p, "with --view serve / --foxglove", "with --view serve")
    p.add_argument("--foxglove", action="store_true", help="also serve Foxglove's WebSocket protocol (foxglove-sdk)")
    p.add_argument("--foxglove-port", type=int, default=8765, metavar="N", help="default 8765")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds (default: Ctrl-C)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--json", action="store_true", help="print the integrity report as JSON at the end")
    p.set_defaults(func=cmd_live)

    p = sub.add_parser("campaign", help="campaigns on a URI (a shared mount, s3://, gs://)", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "pull",
        help="copy a URI campaign into a local folder, every run checked against its catalogue digest",
        description="'sim sweep --campaign URI' lets the workers write the runs to a URI every node reaches; "
        "the other tools read a local campaign: pull copies the runs and the catalogue (again: only what is "
        "new or changed), and names what it could not copy.",
        parents=[common],
    )
    q.add_argument("uri", help="the campaign, say file:///mnt/shared/camp or s3://bucket/camp")
    q.add_argument("dest", help="a local folder (created if missing)")
    q.add_argument("--json", action="store_true", help="print JSON")
    q.set_defaults(func=cmd_campaign_pull)

    p = sub.add_parser("report", help="report.md and a self-contained report.html with figures", parents=[common])
    p.add_argument("--campaign", required=True, metavar="DIR", help="the campaign to report on")
    p.add_argument("--name", default="report", help="CAMPAIGN/reports/NAME/ (default report)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser(
        "export", help="files other tools need: the ROS 2 message package, a Foxglove layout", parents=[common]
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "ros2-package",
        help="the workbench_msgs ROS 2 interface package (so that ros2 bag play publishes every topic)",
        parents=[common],
    )
    q.add_argument("--out", default=".", metavar="DIR", help="folder to write workbench_msgs/ into (default: here)")
    q.set_defaults(func=cmd_export_ros2)
    q = psub.add_parser(
        "foxglove-layout", help="a Foxglove layout for a run (3D, attitude, DSE, tracks)", parents=[common]
    )
    q.add_argument("--out", default="workbench-layout.json", metavar="FILE", help="default: workbench-layout.json")
    q.set_defaults(func=cmd_export_layout)

    from workbench import mcap_cli, results_cli  # noqa: PLC0415 - their own modules: flags beside handlers

    mcap_cli.register(sub, common)
    results_cli.register(sub, common)
    EXAMPLES.update(mcap_cli.EXAMPLES | results_cli.EXAMPLES)

    p = sub.add_parser("demo", help="run the main job: a campaign of runs, checked with doctor", parents=[common])
    p.add_argument("--out", default="demo_out", metavar="DIR", help="campaign folder (default: demo_out)")
    p.add_argument("--quick", action="store_true", help="fewer runs")
    p.set_defaults(func=cmd_demo)
    _add_examples(parser)
    return parser


def reference() -> str:
    """docs/cli.md: every command's --help, in the parser's order (a test keeps the file current)."""
    import os  # noqa: PLC0415

    os.environ["COLUMNS"] = "100"  # the same wrapping wherever it is made
    lines = [
        "# Command reference",
        "",
        "Every command's `--help`, generated from the parser: `python -m workbench.cli --reference > docs/cli.md`",
        f"(`tests/test_cli.py` fails when this file is not what the parser says; made with Python "
        f"{sys.version_info.major}.{sys.version_info.minor}, whose argparse wraps it so).",
        "",
    ]

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        lines.extend([f"## `{path}`", "", "```text", parser.format_help().rstrip(), "```", ""])
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{path} {name}")

    walk(build_parser(), "workbench")
    return "\n".join(lines).rstrip() + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    import signal  # noqa: PLC0415
    import threading  # noqa: PLC0415

    if threading.current_thread() is threading.main_thread():
        # Ctrl-C stops every command, also one started where SIGINT was ignored (a shell's
        # background job, a service manager): Python then installs no handler of its own
        signal.signal(signal.SIGINT, signal.default_int_handler)
    if list(argv if argv is not None else sys.argv[1:]) == ["--reference"]:
        sys.stdout.write(reference())
        return 0
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        from workbench.core.config import vehicle_config  # noqa: PLC0415

        cfg = load_config(args.config, vehicle_config(getattr(args, "vehicle", None)))
        set_limits(
            Limits(
                cfg.logfile.max_chunk_mib << 20,
                cfg.logfile.max_ratio,
                cfg.logfile.floor_mib << 20,
                cfg.logfile.max_memory_mib << 20,
            )
        )  # [logfile]: the bounds every MCAP read in this process keeps
        campaign = getattr(args, "campaign", None)
        if campaign is not None and is_uri(campaign) and args.func is not cmd_sim_sweep:
            raise WorkbenchError(
                f"{campaign}: only 'sim sweep' writes to a URI campaign; copy it here first with "
                f"'workbench campaign pull {campaign} DIR' and give DIR"
            )
        return int(args.func(args, cfg))
    except WorkbenchError as err:
        print(f"workbench: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("workbench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except OSError as err:  # a missing file, a full disk, a folder we may not write: one line, no traceback
        where = f"{err.filename}: " if err.filename else ""
        print(f"workbench: error: {where}{err.strerror or err} (check the path and its permissions)", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
