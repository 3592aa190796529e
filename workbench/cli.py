"""The ``workbench`` command: parses arguments, calls the Python API, prints tables or JSON.

Expected failures (bad input, damaged files) are ``WorkbenchError``s: one line on stderr, exit
code 2, no traceback. Logic lives in the packages; this module only presents it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from workbench import __version__
from workbench.core.config import Config, load_config
from workbench.core.errors import WorkbenchError
from workbench.core.records import Limits, set_limits


def table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A plain aligned text table."""
    if not rows:
        return "(none)"
    cols = list(columns or rows[0].keys())

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            if math.isinf(v):
                return "inf" if v > 0 else "-inf"
            text = f"{v:.4g}"
            return "0" if float(text) == 0 else text  # never "-0"
        return "" if v is None else str(v)

    cells = [[fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    line = "  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    return "\n".join([line, sep, *body])


def _json(obj: Any) -> str:
    def default(o: Any) -> Any:
        if hasattr(o, "tolist"):
            return o.tolist()
        return str(o)

    def clean(o: Any) -> Any:
        if isinstance(o, float) and not math.isfinite(o):
            return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
        if isinstance(o, dict):
            return {k: clean(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [clean(v) for v in o]
        return o

    return json.dumps(clean(obj), indent=2, default=default)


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
        print(_json(data))
        return 0

    def show(prefix: str, values: dict[str, Any]) -> None:
        print(f"[{prefix}]")
        nested = {k: v for k, v in values.items() if isinstance(v, dict)}
        for key, value in values.items():
            if key not in nested:
                print(
                    f"{key} = {_json(value) if isinstance(value, list | tuple) else value}".replace("\n", "").replace(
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
        print(_json(out))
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
            _json(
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
        print(_json(rep.to_dict()))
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
        print(_json(rep.to_dict()))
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
    from sims.scenario import encounter, preset_scenario, preset_size, validate_request  # noqa: PLC0415

    if args.preset is not None:
        preset_size(args.preset)  # one clear line for an unknown preset
        if args.condition is not None:
            raise WorkbenchError("give either --preset or --condition, not both")
        if args.seed < 0:
            raise WorkbenchError(f"seed must be a non-negative integer, got {args.seed}")
        if args.preset == "paper-500":
            sc = preset_scenario(args.preset, args.seed, cfg)  # --seed picks the run 0..499
        else:
            sc = preset_scenario(args.preset, 0, cfg, seed=args.seed)
    else:
        if args.condition is None:
            raise WorkbenchError("give --preset NAME, or --condition N with --slope-kind and --slope")
        kind = args.slope_kind
        slope = args.slope if args.slope is not None else (0.0 if kind == "flat" else 9.0)
        validate_request(args.condition, kind, slope, args.seed, cfg)
        sc = encounter(args.condition, kind, slope, args.seed, cfg, ground=args.ground)
    for warning in sc.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    row = simulate(sc, args.out, cfg, args.backend)
    if args.json:
        print(_json(row))
    else:
        print(f"{row['run_id']}: {row['outcome']} -> {row['path']}")
        print(table([{k: row[k] for k in ("min_clearance_m", "dse_max", "time_s", "path_length_m")}]))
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
    skipped = sum(bool(r.get("skipped")) for r in rows)
    ok = sum(r["outcome"] == "success" for r in rows)
    if args.json:
        print(
            _json({"campaign": str(args.campaign), "runs": len(rows), "skipped": skipped, "success": ok, "rows": rows})
        )
        return 0
    print(
        f"\n{args.preset}: {len(rows)} runs ({skipped} already done), {ok} succeeded ({100 * ok / max(1, len(rows)):.1f}%)"
    )
    print(table(summary(rows)))
    for r in rows:
        if r.get("redone"):
            print(f"redone {r['run_id']}: its earlier file could not be trusted ({r['redone']})")
    failed = [r for r in rows if r["outcome"] != "success"]
    if failed:
        print("\nnot successful:")
        print(table(failed, ["run_id", "outcome", "min_clearance_m", "dse_max", "time_s"]))
    print(f"\ncatalogue: {Path(args.campaign) / 'catalog.parquet'}")
    return 0


def _topic_overrides(items: list[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or []:
        contract, sep, source = item.partition("=")
        if not sep or not contract.startswith("/") or not source:
            raise WorkbenchError(f"--topic {item!r}: use CONTRACT=SOURCE, e.g. --topic /imu=/imu/data_raw")
        out[contract] = source
    return out


def cmd_ingest(args: argparse.Namespace, cfg: Config) -> int:
    from ingest.runner import ingest  # noqa: PLC0415

    fmt = None if args.format == "auto" else args.format
    rows = ingest(
        args.paths,
        args.campaign,
        fmt=fmt,
        mapping=args.mapping,
        workers=args.workers,
        executor=args.executor,
        topics=_topic_overrides(args.topic),
        imu_mount=args.imu_mount,
    )
    if args.json:
        out = []
        for r in rows:
            topics = {
                t: {k: v.get(k) for k in ("kind", "source", "time_base", "read", "written", "quarantined", "reasons")}
                for rep in r["reports"]
                for t, v in rep["topics"].items()
            }
            out.append(
                {
                    "run_id": r["run_id"],
                    "status": r["status"],
                    "output": r["path"],
                    "error": r.get("error"),
                    "sources": [rep["source_file"] for rep in r["reports"]],
                    "topics": topics,
                    "damage": [rep["damage"] for rep in r["reports"]],
                    "choices": [c for rep in r["reports"] for c in rep["choices"]],
                    "not_written": [c for rep in r["reports"] for c in rep["not_written"]],
                }
            )
        print(_json({"campaign": str(args.campaign), "runs": out}))
    else:
        for r in rows:
            if r["status"] == "error":
                print(f"{r['run_id']}: error: {r['error']}")
                continue
            if r["status"] == "skipped":
                print(f"{r['run_id']}: already in the campaign (same sha256, output sound), skipped")
                continue
            if r.get("redone"):
                print(f"{r['run_id']}: re-ingested, the earlier output could not be trusted ({r['redone']})")
            print(f"\n{r['run_id']} -> {r['path']}")
            for rep in r["reports"]:
                print_ingest_report(rep)
    errors = [r for r in rows if r["status"] == "error"]
    if errors and not args.json:
        print(f"\n{len(errors)} of {len(rows)} runs could not be ingested", file=sys.stderr)
    return 1 if errors else 0


def print_ingest_report(rep: dict[str, Any]) -> None:
    """One source's integrity report as the terminal shows it."""
    offset = f", clock offset {rep['clock_offset_s']:+.3f} s" if rep.get("clock_offset_s") is not None else ""
    print(f"  {rep['source_file']} ({rep['format']}, sha256 {rep['sha256'][:12]}, clock: {rep['clock']}{offset})")
    trows = [
        {
            "topic": t,
            "from": (v.get("source") or "")[:38] if v.get("kind") == "contract" else "(source stream)",
            "read": v["read"],
            "written": v["written"],
            "quarantined": v["quarantined"],
            "rate_hz": v["rate_hz"],
            "gaps": v["gaps"],
            "why": "; ".join(f"{k} x{c}" for k, c in v["reasons"].items()),
        }
        for t, v in rep["topics"].items()
    ]
    print("  " + table(trows).replace("\n", "\n  "))
    bases = sorted({v.get("time_base", "") for v in rep["topics"].values() if v.get("time_base")})
    if bases:
        print(f"  time bases: {'; '.join(bases)}")
    d = rep.get("damage") or {}
    if d.get("skipped") or d.get("truncated"):
        lost = d.get("records_lost_estimated")
        ranges = ", ".join(f"{x['start']}..{x['end']}" for x in d["skipped"][:5]) + (
            " ..." if len(d["skipped"]) > 5 else ""
        )
        print(
            f"  DAMAGE: {sum(x['bytes'] for x in d['skipped'])} bytes skipped ({ranges or 'none'})"
            f"{'; ' + d['truncated'] if d.get('truncated') else ''}; records lost: "
            f"{'unknown' if lost is None else f'about {lost}'}{' (' + d['estimate_basis'] + ')' if d.get('estimate_basis') else ''}"
        )
    for c in rep.get("choices", []):
        if c["alternatives"] or c["how"] == "override":
            scores = ", ".join(f"{k} {v['score']:.2f}" for k, v in c["scores"].items())
            print(f"  choice: {c['contract']} <- {c['chosen']} ({c['how']}; scores {scores}); {c['hint']}")
    m = rep.get("mounting")
    if m and m.get("found"):
        print(
            f"  imu mounting: gravity at rest {m['gravity_off_z_deg']} deg from +z, rotation {m['rotation_rpy_deg']} deg; "
            f"applied: {m['applied'] or 'no (within 10 deg of level)'}"
        )
    by_reason: dict[str, list[str]] = {}
    for nw in rep.get("not_written", []):
        by_reason.setdefault(nw["reason"], []).append(nw["source"])
    for reason, names in by_reason.items():
        shown = ", ".join(names[:12]) + (f" and {len(names) - 12} more" if len(names) > 12 else "")
        print(f"  not written ({reason}): {shown}")
    for note in rep["notes"][:6]:
        print(f"  note: {note}")


def cmd_analyze_stability(args: argparse.Namespace, cfg: Config) -> int:
    import numpy as np  # noqa: PLC0415

    from analysis.stability import events, stability_series  # noqa: PLC0415

    out = []
    for run in args.runs:
        frame, info = stability_series(run, cfg)
        ev = events(frame)
        t = frame["log_time"].to_numpy()
        out.append(
            {
                "run": run,
                **info,
                "samples": frame.height,
                "duration_s": (int(t[-1]) - int(t[0])) / 1e9 if t.size else 0.0,
                "dse_max": float(np.nanmax(frame["dse"].to_numpy())),
                "dse_off_max": float(np.nanmax(frame["dse_off"].to_numpy())),
                "dse_literal_max": float(np.nanmax(frame["dse_literal"].to_numpy())),
                "dse_critical": cfg.stability.dse_critical,
                "events": ev.to_dicts(),
            }
        )
    if args.json:
        print(_json({"runs": out}))
        return 0
    for r in out:
        print(
            f"{r['run']}: DSE max {r['dse_max']:.3f} ({r['slope_factor']}; off {r['dse_off_max']:.3f}, literal {r['dse_literal_max']:.3f}) vs critical {r['dse_critical']:.2f}; slope {r['slope_deg']:.1f} deg from {r['slope_source']}"
        )
        print(
            table(r["events"], ["limit", "start_s", "duration_s", "peak", "samples"])
            if r["events"]
            else "  no limit crossed"
        )
    return 0


def cmd_analyze_peaks(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.peaks import ROWS, peaks, table_csv, table_md  # noqa: PLC0415

    cols = [peaks(run, cfg) for run in args.runs]
    if args.json:
        print(_json({"runs": cols}))
    elif args.csv:
        print(table_csv(cols))
    elif args.md:
        print(table_md(cols))
    else:
        rows = [{"indicator": label, **{Path(c["run"]).stem: c["values"][label] for c in cols}} for label, _ in ROWS]
        print(table(rows))
        print(f"axes: {cols[0]['axes']}")
    return 0


def cmd_analyze_compare(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.compare import compare  # noqa: PLC0415

    res = compare(args.sim, args.field, cfg, args.wheel_radius)
    if args.json:
        print(_json(res))
        return 0
    print(f"sim {res['sim']}\nfield {res['field']}")
    print(
        f"aligned on the start of motion ({res['start_offset_s']:+.3f} s) and cross-correlation ({res['lag_s']:+.2f} s); overlap {res['overlap_s']:.1f} s, steady {100 * res['steady_fraction']:.0f}%"
    )
    print(
        f"centre speed ({res['speed_source']}), steady state: average relative error {res['speed_are_pct']:.2f}% (paper 6.5%)"
    )
    print(f"heading: maximum error {res['heading_max_error_deg']:.2f} deg (paper 2 deg)")
    print(table([{"channel": k, **v} for k, v in res["channels"].items()]))
    return 0


def cmd_analyze_kinematics(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.compare import kinematics_fit  # noqa: PLC0415

    rows = [kinematics_fit(run, cfg, args.wheel_radius) for run in args.runs]
    if args.json:
        print(_json({"runs": rows}))
        return 0
    for r in rows:
        lo, hi = r["ci95_m"]
        print(
            f"{r['run']}: effective track width {r['effective_width_m']:.3f} m (95% CI {lo:.3f}-{hi:.3f}), "
            f"{r['effective_width_m'] / r['gauge_m']:.2f} x gauge; paper D + 2b = {r['paper_width_m']:.2f} m; "
            f"{r['samples']} samples, R^2 {r['r2']:.2f}, yaw rate from {r['yaw_rate_source']}; "
            f"ICR offset {r['icr_x_m']:+.3f} m (95% CI {r['icr_x_ci95_m'][0]:+.3f} to {r['icr_x_ci95_m'][1]:+.3f})"
        )
    return 0


def cmd_dataset_export(args: argparse.Namespace, cfg: Config) -> int:
    import json as _j  # noqa: PLC0415

    from analysis.dataset import export  # noqa: PLC0415

    out = export(args.campaign, args.name, window=args.window, rate_hz=args.rate, seed=args.seed)
    manifest = _j.loads((out / "manifest.json").read_text())
    if args.json:
        print(_json({"dataset": str(out), **manifest}))
        return 0
    print(
        f"data set {out}: {len(manifest['sources'])} runs, window {manifest['window']} steps at {manifest['rate_hz']:g} Hz"
    )
    rows = [
        {
            "set": k,
            **{f"{s} runs": len(v["runs"][s]) for s in ("train", "val", "test")},
            **{f"{s} windows": v["windows"][s] for s in ("train", "val", "test")},
        }
        for k, v in manifest["sets"].items()
    ]
    print(table(rows))
    return 0


def cmd_report(args: argparse.Namespace, cfg: Config) -> int:
    from analysis.report import summary, write_report  # noqa: PLC0415

    out = summary(write_report(args.campaign, cfg, args.name))
    if args.json:
        print(_json(out))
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


def cmd_train(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.train import train  # noqa: PLC0415

    opts = _train_options(args, slope_class=args.slope_class, seed=args.seed)
    m = train(args.dataset, args.model, opts, out=args.out, config=cfg, progress=not args.json)
    if args.json:
        print(_json(m))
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
    )
    if args.json:
        print(_json({k: v for k, v in res.items() if k not in ("per_run_are", "run_slope_deg")}))
        return 0
    print(Path(res["markdown"]).read_text().split("![")[0].rstrip())
    print(
        f"\n{len(res['fits'])} fits in {res['wall_s']:.0f} s; wrote {res['markdown']} and {len(res['figures'])} figures"
    )
    return 0


def cmd_evaluate_dataset(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.model.train import score  # noqa: PLC0415

    res = score(args.model, args.dataset, args.split)
    if args.json:
        print(_json(res))
        return 0
    print(f"{res['model']} on {res['dataset']} ({res['slope_class']}, {res['split']}: {res['windows']} windows)")
    print(table([{k: res[k] for k in ("are_pct", "loss", "mae", "rmse")}]))
    return 0


def cmd_evaluate_closed_loop(args: argparse.Namespace, cfg: Config) -> int:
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
    )
    if args.json:
        print(_json(res))
        return 0
    print(
        f"{res['runs']} scenarios of {res['preset']} ({res['backend']}), seeds {res['seed_base']}+index, model vs expert"
    )
    print(closed_loop.markdown(res))
    return 0


def cmd_view(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.viz.data import ViewError  # noqa: PLC0415
    from workbench.viz.recording import build_campaign, build_run, save  # noqa: PLC0415

    if (args.run is None) == (args.campaign is None):
        raise ViewError("give one RUN.mcap or --campaign DIR (see 'workbench view --help')")
    if args.filter and not args.campaign:
        raise ViewError("--filter selects runs of a --campaign")
    if args.campaign:
        rec, bp, notes, runs = build_campaign(args.campaign, cfg, args.filter)
        default = Path(args.campaign) / "recordings" / f"campaign{'-filtered' if args.filter else ''}.rrd"
    else:
        rec, bp, notes, runs = build_run(args.run, cfg, compare=args.compare)
        run_path = Path(args.run)
        base = run_path.parent.parent if run_path.parent.name == "runs" else run_path.parent
        stem = runs[0].run_id + (f"-vs-{runs[1].run_id}" if len(runs) > 1 else "")
        default = base / "recordings" / f"{stem}.rrd"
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
        from workbench.viz.serve import serve  # noqa: PLC0415

        proc, url = serve(out, args.bind, args.port, args.grpc_port)
        print(f"serving {len(runs)} run(s) from {out}: open {url} (Ctrl-C stops)", flush=True)
        try:
            proc.wait()
        except KeyboardInterrupt:
            pass
        finally:
            proc.terminate()
            proc.wait(timeout=10)
        return 0
    size = out.stat().st_size
    if args.json:
        print(_json({"recording": str(out), "bytes": size, "runs": [r.run_id for r in runs], "notes": notes}))
    else:
        print(f"wrote {out} ({size / 1e6:.1f} MB, {len(runs)} run(s)); open it with: rerun {out}")
    return 0


def cmd_demo(args: argparse.Namespace, cfg: Config) -> int:
    from workbench.demo import run_demo  # noqa: PLC0415

    return run_demo(Path(args.out), cfg, quick=args.quick)


# ------------------------------------------------------------------------------- parser


def build_parser() -> argparse.ArgumentParser:
    # --config is accepted before or after the command; the sub-parsers must not reset it.
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--config", metavar="FILE", default=argparse.SUPPRESS, help="TOML file overriding the paper's values"
    )
    parser = argparse.ArgumentParser(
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
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="print the full report as JSON")
    p.set_defaults(func=cmd_doctor)

    p = sub.add_parser("recover", help="salvage a truncated or corrupt MCAP file into a new one", parents=[common])
    p.add_argument("input", metavar="IN")
    p.add_argument("output", metavar="OUT")
    p.add_argument("--json", action="store_true", help="print the recovery report as JSON")
    p.set_defaults(func=cmd_recover)

    p = sub.add_parser("sim", help="simulate closed-loop runs", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "run",
        help="one closed-loop run to an MCAP file",
        description="One closed-loop run of the expert: a preset, or a scripted encounter of a Table I condition.",
        parents=[common],
    )
    q.add_argument(
        "--backend", default="physics", choices=["physics", "kinematic"], help="run backend (default: physics)"
    )
    q.add_argument(
        "--preset",
        metavar="NAME",
        help="a named scenario: paper-500 (--seed picks run 0..499), field-1, field-2, field-3",
    )
    q.add_argument("--condition", type=int, metavar="N", help="Table I condition 1..15")
    q.add_argument("--slope-kind", default="flat", choices=["flat", "uphill", "downhill", "cross"])
    q.add_argument(
        "--slope", type=float, default=None, metavar="DEG", help="slope angle, 0-45 deg (default 0 flat, 9 otherwise)"
    )
    q.add_argument(
        "--ground",
        default="plane",
        choices=["plane", "ramp", "rough"],
        help="plane slope, the paper's test ramp, or rough",
    )
    q.add_argument("--seed", type=int, default=0, metavar="S", help="randomisation seed (>= 0)")
    q.add_argument("--out", required=True, metavar="FILE.mcap")
    q.add_argument("--json", action="store_true", help="print the outcome as JSON")
    q.set_defaults(func=cmd_sim_run)
    q = psub.add_parser(
        "sweep",
        help="run a preset's runs into a campaign (resumable)",
        description="Run every run of a preset into DIR/runs/*.mcap and DIR/catalog.parquet; finished runs are skipped.",
        parents=[common],
    )
    q.add_argument("--preset", required=True, metavar="NAME", help="paper-500, field-1, field-2 or field-3")
    q.add_argument("--campaign", required=True, metavar="DIR")
    q.add_argument("--backend", default="physics", choices=["physics", "kinematic"])
    q.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, metavar="N", help="parallel workers (default: all cores)"
    )
    q.add_argument("--limit", type=int, default=None, metavar="N", help="only the first N runs")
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
        "A folder with a manifest.toml is one run of several files.",
        parents=[common],
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="files or folders")
    p.add_argument("--campaign", required=True, metavar="DIR")
    p.add_argument("--format", default="auto", help="auto (detect) or csv, ulog, dataflash, rosbag, mat, witmotion")
    p.add_argument(
        "--mapping", metavar="FILE", help="TOML mapping (default: a shipped one whose source pattern matches)"
    )
    p.add_argument("--workers", type=int, default=1, metavar="N")
    p.add_argument("--executor", default="local", choices=["local", "ray"])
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
    p.add_argument("--json", action="store_true", help="per source: output path and per-topic counts")
    p.set_defaults(func=cmd_ingest)

    p = sub.add_parser("analyze", help="analyses of runs: stability (DSE, events) and Table VI peaks", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "stability", help="DSE per sample (both slope-factor modes) and limit crossings", parents=[common]
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_analyze_stability)
    q = psub.add_parser("peaks", help="the paper's Table VI for each run", parents=[common])
    q.add_argument("runs", nargs="+", metavar="RUN.mcap")
    fmt = q.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true")
    fmt.add_argument("--md", action="store_true", help="a markdown table")
    fmt.add_argument("--csv", action="store_true")
    q.set_defaults(func=cmd_analyze_peaks)
    q = psub.add_parser("compare", help="virtual vs real (Fig. 13): speed and heading errors", parents=[common])
    q.add_argument("sim", metavar="SIM.mcap")
    q.add_argument("field", metavar="FIELD.mcap")
    q.add_argument(
        "--wheel-radius",
        type=float,
        default=None,
        metavar="M",
        help="m per rad of /tracks/state (default: the drive wheel's)",
    )
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_analyze_compare)
    q = psub.add_parser(
        "kinematics", help="fit the effective track width from track speeds and yaw rate", parents=[common]
    )
    q.add_argument("runs", nargs="+", metavar="RUN.mcap")
    q.add_argument(
        "--wheel-radius",
        type=float,
        default=None,
        metavar="M",
        help="m per unit of /tracks/state velocity (1 for m/s logs)",
    )
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_analyze_kinematics)

    p = sub.add_parser("dataset", help="training data sets from a campaign", parents=[common])
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser(
        "export", help="windows of the 12 features and the expert's track speeds, split by run", parents=[common]
    )
    q.add_argument("--campaign", required=True, metavar="DIR")
    q.add_argument("--name", required=True)
    q.add_argument("--window", type=int, default=10, metavar="T", help="steps per window (default 10)")
    q.add_argument("--rate", type=float, default=20.0, metavar="HZ", help="control grid rate (default 20 Hz)")
    q.add_argument("--seed", type=int, default=0, help="seed of the split")
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_dataset_export)

    def training_args(q: argparse.ArgumentParser) -> None:
        q.add_argument("--epochs", type=int, default=2000, metavar="N", help="at most N epochs (paper: 2000)")
        q.add_argument("--lr", type=float, default=0.005, help="Adam's initial learning rate (paper: 0.005)")
        q.add_argument("--batch", type=int, default=20, help="batch size (paper: 20)")
        q.add_argument(
            "--patience", type=int, default=20, metavar="N", help="stop after N epochs without a better validation loss"
        )
        q.add_argument(
            "--stride",
            type=int,
            default=1,
            metavar="K",
            help="an epoch visits every K-th training window (default 1: all)",
        )
        q.add_argument("--threads", type=int, default=1, help="torch threads per fit (default 1)")

    p = sub.add_parser("train", help="train one model on a data set (checkpoint, ONNX, metrics.json)", parents=[common])
    p.add_argument("--dataset", required=True, metavar="DIR", help="a folder written by 'dataset export'")
    p.add_argument("--model", required=True, help="attention_lstm, gru, lstm, lstm_cnn, rnn, bp, ridge or lookup")
    p.add_argument("--slope-class", default="pooled", choices=("updown", "cross", "pooled"), help="default pooled")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", default=None, metavar="DIR", help="default: CAMPAIGN/models/<dataset>-<class>-<model>-s<seed>"
    )
    training_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_train)

    p = sub.add_parser(
        "evaluate", help="Table V comparison and closed-loop evaluation of learned models", parents=[common]
    )
    psub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    q = psub.add_parser("table-v", help="every model on the same splits and seeds, per slope class", parents=[common])
    q.add_argument("--dataset", required=True, metavar="DIR")
    q.add_argument("--seeds", type=int, default=3, metavar="N", help="seeds 0..N-1 per model (default 3)")
    q.add_argument("--models", default=None, help="comma-separated subset (default: all eight)")
    q.add_argument("--classes", default="updown,cross", help="slope classes (default updown,cross, as the paper)")
    q.add_argument("--workers", type=int, default=2, help="fits in parallel, one thread each (default 2)")
    q.add_argument("--out", default=None, metavar="DIR", help="default: CAMPAIGN/reports/table-v-<dataset>")
    training_args(q)
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_evaluate_table_v)
    q = psub.add_parser("dataset", help="score a trained checkpoint on a data set's split", parents=[common])
    q.add_argument("--model", required=True, metavar="CKPT", help="model.pt (or its folder)")
    q.add_argument("--dataset", required=True, metavar="DIR")
    q.add_argument("--split", default="test", choices=("train", "val", "test"))
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_evaluate_dataset)
    q = psub.add_parser(
        "closed-loop", help="a checkpoint drives the simulator; the expert drives the same seeds", parents=[common]
    )
    q.add_argument("--model", required=True, metavar="CKPT", help="model.pt (or its folder) from 'workbench train'")
    q.add_argument("--preset", required=True, help="paper-500, field-1, field-2 or field-3")
    q.add_argument("--runs", type=int, default=100, metavar="N", help="scenarios to drive (default 100)")
    q.add_argument("--seed-base", type=int, default=100_000, help="scenario i gets seed BASE+i (default 100000)")
    q.add_argument("--backend", default="physics", choices=("physics", "kinematic"))
    q.add_argument("--workers", type=int, default=2)
    q.add_argument("--json", action="store_true")
    q.set_defaults(func=cmd_evaluate_closed_loop)

    p = sub.add_parser(
        "view",
        help="a rerun recording of a run, a run over its twin (--compare), or a campaign",
        parents=[common],
        description="Build a rerun recording (3D scene, sonar, attitude/DSE/track plots, expert phase) with its "
        "default blueprint. By default it is saved to CAMPAIGN/recordings/<run>.rrd; --spawn opens a viewer, "
        "--serve-web serves it to a browser.",
    )
    p.add_argument("run", nargs="?", metavar="RUN.mcap")
    p.add_argument(
        "--compare", metavar="OTHER.mcap", help="lay a second run over the first, aligned as 'analyze compare' aligns"
    )
    p.add_argument("--campaign", metavar="DIR", help="every run of a campaign in one recording, one subtree per run")
    p.add_argument(
        "--filter",
        metavar="EXPR",
        help="with --campaign: an SQL condition on catalog.parquet, e.g. \"condition = 4 AND outcome <> 'success'\"",
    )
    dest = p.add_mutually_exclusive_group()
    dest.add_argument("--save", metavar="OUT.rrd", help="write the recording here")
    dest.add_argument("--spawn", action="store_true", help="send it to a rerun viewer started here")
    dest.add_argument(
        "--serve-web", action="store_true", help="save it, then serve it to a web browser (blocks until Ctrl-C)"
    )
    p.add_argument(
        "--bind",
        default="127.0.0.1",
        metavar="ADDR",
        help="with --serve-web: address to listen on (default 127.0.0.1; 0.0.0.0 for every interface)",
    )
    p.add_argument(
        "--port", type=int, default=9090, metavar="N", help="with --serve-web: web viewer port (default 9090)"
    )
    p.add_argument(
        "--grpc-port",
        type=int,
        default=9876,
        metavar="N",
        help="with --serve-web: port of the data server the viewer reads (default 9876)",
    )
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_view)

    p = sub.add_parser("report", help="report.md and a self-contained report.html with figures", parents=[common])
    p.add_argument("--campaign", required=True, metavar="DIR")
    p.add_argument("--name", default="report")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("demo", help="run the main job: a campaign of runs, checked with doctor", parents=[common])
    p.add_argument("--out", default="demo_out", metavar="DIR", help="campaign folder (default: demo_out)")
    p.add_argument("--quick", action="store_true", help="fewer runs")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = load_config(args.config)
        set_limits(
            Limits(cfg.logfile.max_chunk_mib << 20, cfg.logfile.max_ratio, cfg.logfile.floor_mib << 20)
        )  # [logfile]: the bounds every MCAP read in this process keeps
        return int(args.func(args, cfg))
    except WorkbenchError as err:
        print(f"workbench: error: {err}", file=sys.stderr)
        return err.exit_code
    except KeyboardInterrupt:
        print("workbench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
