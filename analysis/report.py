"""The campaign report for a field day: ``report.md`` and a self-contained ``report.html``.

Campaign figures (every one with the field runs in it): success by Table I condition and slope
kind with the counts in each cell, the runs' DSE maxima against the critical value, the
trajectories with the obstacles, to scale. Per run (every field run; simulated runs that failed
or came near the critical DSE, and the first few others): the DSE against time with 80% and 100%
of the critical value, each Table II channel as a fraction of its limit, attitude and angular
accelerations against time with their limits, the events where the DSE passed 80% and 100% of
critical, and Table VI. An index lists every run with links to its rerun recording (where one
was made) and its integrity report. Colours are the Okabe-Ito palette (colour-blind safe) and
cividis; figures are 150 dpi. The HTML embeds the PNGs and marks, once loaded, how many images
decoded (``data-images-loaded`` on ``<body>``) so that a browser test can check every figure.
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.compare import compare, field_motion
from analysis.derived import attitude, with_derivatives
from analysis.frames import AnalysisError, topic_frame
from analysis.peaks import Column, number, peaks
from analysis.stability import run_integrity, stability_series
from workbench.core import catalog
from workbench.core.config import DSE_CHANNELS, Config
from workbench.core.contract import ATTACHMENT_INTEGRITY, ATTACHMENT_SCENARIO
from workbench.core.doctor import integrity_reports
from workbench.core.errors import WorkbenchError
from workbench.core.files import atomic_folder
from workbench.core.frames import enu_of, valid_fixes
from workbench.core.logfile import LogReader
from workbench.core.plots import pyplot, save_figure
from workbench.core.store import local_campaign

KINDS = ("flat", "uphill", "downhill", "cross")
OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#CC79A7", "#56B4E9", "#D55E00", "#F0E442", "#000000")
DPI = 150
PER_RUN_SIM = 12  # simulated runs shown one by one, beyond those that failed or came near critical
NEAR = 0.8  # "near critical": DSE above this fraction of it


def _runs(root: Path) -> list[tuple[Path, dict[str, str]]]:
    out = []
    for p in sorted((root / "runs").glob("*.mcap")):
        with LogReader(p) as r:
            out.append((p, r.metadata().get("run", {})))
    return out


def _save(fig: Any, path: Path) -> None:
    save_figure(fig, path, dpi=DPI)


# ============================================================================== campaign figures


def _fig_success(cat: pl.DataFrame, path: Path) -> str:
    conds = sorted({int(c) for c in cat["condition"].drop_nulls().to_list()})
    grid = np.full((len(conds), len(KINDS)), np.nan)
    text = [["" for _ in KINDS] for _ in conds]
    for i, c in enumerate(conds):
        for j, k in enumerate(KINDS):
            sel = cat.filter((pl.col("condition") == c) & (pl.col("slope_kind") == k))
            if sel.height:
                ok = int((sel["outcome"] == "success").sum())
                grid[i, j] = 100.0 * ok / sel.height
                text[i][j] = f"{ok}/{sel.height}"
    fig, ax = pyplot().subplots(figsize=(5.5, max(3.0, 0.38 * len(conds) + 1.2)))
    im = ax.imshow(grid, vmin=0, vmax=100, cmap="cividis", aspect="auto")
    ax.set_xticks(range(len(KINDS)), KINDS)
    ax.set_yticks(range(len(conds)), [str(c) for c in conds])
    ax.set_ylabel("Table I condition")
    ax.set_title("successful runs / runs, by condition and slope kind")
    for i in range(len(conds)):
        for j in range(len(KINDS)):
            if text[i][j]:
                ax.text(
                    j,
                    i,
                    text[i][j],
                    ha="center",
                    va="center",
                    fontsize=8,
                    color="white" if grid[i, j] < 60 else "black",
                )
    fig.colorbar(im, ax=ax, label="success rate (%)")
    _save(fig, path)
    return "Successful runs out of all runs (cell text) by Table I condition and slope kind (colour: rate)"


def _fig_dse(sim: pl.DataFrame, field: dict[str, float], crit: float, path: Path) -> str:
    fig, ax = pyplot().subplots(figsize=(7.5, 3.6))
    values = [v for v in sim["dse_max"].drop_nulls().to_list() if math.isfinite(v)] if sim.height else []
    values += [v for v in field.values() if math.isfinite(v)]
    hi = max([crit * 1.05, *values]) if values else crit * 1.05
    bins = np.linspace(0, hi, 31).tolist()
    for k, colour in zip(KINDS, OKABE_ITO, strict=False):
        v = sim.filter(pl.col("slope_kind") == k)["dse_max"].drop_nulls().to_numpy() if sim.height else np.zeros(0)
        if v.size:
            ax.hist(v, bins=bins, alpha=0.65, color=colour, label=f"simulated, {k} ({v.size})")
    if field:
        fv = np.array([v for v in field.values() if math.isfinite(v)])
        ax.hist(fv, bins=bins, color=OKABE_ITO[7], histtype="step", linewidth=2, label=f"field runs ({fv.size})")
        for name, value in field.items():
            if math.isfinite(value):
                ax.annotate(
                    name, (value, 0), xytext=(0, 12), textcoords="offset points", rotation=90, fontsize=6, ha="center"
                )
    ax.axvline(crit * NEAR, color=OKABE_ITO[1], linestyle=":", label=f"{NEAR:.0%} of critical ({crit * NEAR:.2f})")
    ax.axvline(crit, color=OKABE_ITO[5], linestyle="--", label=f"critical {crit:.2f}")
    ax.set_xlabel("DSE maximum of a run (offline, from the IMU)")
    ax.set_ylabel("runs")
    ax.legend(fontsize=7)
    _save(fig, path)
    return "The runs' DSE maxima (simulated by slope kind, field runs outlined and named) against the critical value"


def _obstacles(path: Path) -> list[dict[str, Any]]:
    with LogReader(path) as r:
        raw = r.attachments().get(ATTACHMENT_SCENARIO)
    return list(json.loads(raw).get("obstacles", [])) if raw else []


def _fig_paths(runs: list[tuple[Path, dict[str, str]]], path: Path) -> str:
    from matplotlib.patches import Circle, Polygon  # noqa: PLC0415

    fig, ax = pyplot().subplots(figsize=(8, 4.5))
    seen: set[str] = set()
    without: list[str] = []
    for p, meta in runs:
        xy = _track(p)
        if xy is None:
            without.append(p.stem)
            continue
        field = meta.get("source") == "field"
        outcome = "field run" if field else meta.get("outcome", "")
        colour = OKABE_ITO[7] if field else (OKABE_ITO[2] if outcome == "success" else OKABE_ITO[5])
        label = outcome if outcome not in seen else None
        seen.add(outcome)
        ax.plot(
            xy[0],
            xy[1],
            lw=1.2 if field else 0.8,
            ls="--" if field else "-",
            color=colour,
            alpha=0.9 if field else 0.6,
            label=label,
        )
        for ob in _obstacles(p):
            if "r" in ob:
                ax.add_patch(Circle((ob["cx"], ob["cy"]), ob["r"], color="0.45", alpha=0.5))
            elif "hx" in ob:
                c, s_ = math.cos(ob.get("yaw", 0.0)), math.sin(ob.get("yaw", 0.0))
                corners = [(sx * ob["hx"], sy * ob["hy"]) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
                pts = [(ob["cx"] + c * x - s_ * y, ob["cy"] + s_ * x + c * y) for x, y in corners]
                ax.add_patch(Polygon(pts, color="0.45", alpha=0.5))
    ax.plot([], [], "s", color="0.45", alpha=0.5, label="obstacles")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"trajectories of {len(runs)} runs (top view, to scale)")
    ax.legend(fontsize=7, loc="best")
    _save(fig, path)
    note = f"; no odometry or GNSS, so no trajectory: {', '.join(without)}" if without else ""
    return (
        "Trajectories with the obstacles (top view, equal axes; field runs dashed; a run without odometry "
        f"is drawn from its GNSS fixes, east and north of its first fix){note}"
    )


def _track(p: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """x, y of a run: /odom's position, else /gps on a local ENU plane at the first fix."""
    try:
        od = topic_frame(p, "/odom")
        return od["pose.pose.position.x"].to_numpy(), od["pose.pose.position.y"].to_numpy()
    except AnalysisError:
        pass
    try:
        g = topic_frame(p, "/gps")
    except AnalysisError:
        return None
    lat, lon = g["latitude"].to_numpy(), g["longitude"].to_numpy()
    ok = valid_fixes(lat, lon)
    return enu_of(lat[ok], lon[ok]) if ok.sum() >= 2 else None


def _fig_compare(sim: Path, field: Path, path: Path) -> str:
    fig, axes = pyplot().subplots(2, 1, sharex=True, figsize=(7.5, 4.5))
    for p, label, colour in ((sim, "simulated twin", OKABE_ITO[0]), (field, "field run", OKABE_ITO[7])):
        tr = topic_frame(p, "/tracks/state")
        vel = np.asarray(np.stack(tr["velocity"].to_list()), dtype=float).reshape(tr.height, -1)
        t = (tr["log_time"].to_numpy() - int(tr["log_time"][0])) / 1e9
        axes[0].plot(t, vel.mean(axis=1), label=label, color=colour)
        imu = attitude(topic_frame(p, "/imu"))
        yaw = np.unwrap(imu["yaw"].to_numpy())
        ti = (imu["log_time"].to_numpy() - int(imu["log_time"][0])) / 1e9
        axes[1].plot(ti, np.degrees(yaw - yaw[0]), label=label, color=colour)
    axes[0].set_ylabel("drive-wheel speed (rad/s)")
    axes[1].set_ylabel("heading change (deg)")
    axes[1].set_xlabel("time since start (s)")
    axes[0].legend(fontsize=8)
    _save(fig, path)
    return f"{field.stem} against its simulated twin {sim.stem}"


# ============================================================================== per run


def _segments(mask: np.ndarray) -> list[tuple[int, int]]:
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.nonzero(edges == 1)[0].tolist(), np.nonzero(edges == -1)[0].tolist(), strict=True))


def dse_events(frame: pl.DataFrame, crit: float) -> list[dict[str, Any]]:
    """Where the DSE passed 80% and 100% of the critical value: start, duration, peak."""
    t = frame["log_time"].to_numpy()
    d = np.nan_to_num(frame["dse"].to_numpy(), nan=0.0)
    out = []
    for level, name in ((NEAR, f"DSE >= {NEAR:.0%} of critical"), (1.0, "DSE >= critical")):
        for a, b in _segments(d >= level * crit):
            out.append(
                {
                    "event": name,
                    "start_s": (int(t[a]) - int(t[0])) / 1e9,
                    "duration_s": (int(t[b - 1]) - int(t[a])) / 1e9,
                    "peak": float(d[a:b].max()),
                }
            )
    return out


def _fig_run(p: Path, frame: pl.DataFrame, config: Config, path: Path) -> str:
    st = config.stability
    crit = st.dse_critical
    t = (frame["log_time"].to_numpy() - int(frame["log_time"][0])) / 1e9
    imu = with_derivatives(attitude(topic_frame(p, "/imu")), config.analysis)
    ti = (imu["log_time"].to_numpy() - int(imu["log_time"][0])) / 1e9
    fig, axes = pyplot().subplots(4, 1, sharex=True, figsize=(8, 8.4))
    ax = axes[0]
    ax.plot(t, frame["dse"].to_numpy(), color=OKABE_ITO[0], lw=1, label="DSE (offline)")
    ax.axhline(crit * NEAR, color=OKABE_ITO[1], ls=":", label=f"{NEAR:.0%} of critical")
    ax.axhline(crit, color=OKABE_ITO[5], ls="--", label=f"critical {crit:.2f}")
    ax.set_ylabel("DSE")
    ax.legend(fontsize=7, loc="upper right")
    ax = axes[1]
    for k, (name, lim) in enumerate(zip(DSE_CHANNELS, st.limits, strict=True)):
        ax.plot(t, np.abs(frame[name].to_numpy()) / lim, lw=0.8, color=OKABE_ITO[k], label=f"|{name}| / {lim:g}")
    ax.axhline(1.0, color=OKABE_ITO[5], ls="--", lw=1)
    ax.set_ylabel("channel / Table II limit")
    ax.legend(fontsize=6, ncol=3, loc="upper right")
    ax = axes[2]
    for k, a in enumerate(("roll", "pitch")):
        ax.plot(ti, np.degrees(imu[a].to_numpy()), lw=0.9, color=OKABE_ITO[k], label=f"{a} (deg)")
    ax.axhline(st.beta_max_deg, color=OKABE_ITO[5], ls="--", lw=0.8, label=f"beta limit {st.beta_max_deg:g} deg")
    ax.axhline(-st.beta_max_deg, color=OKABE_ITO[5], ls="--", lw=0.8)
    ax.set_ylabel("attitude (deg)")
    ax.legend(fontsize=7, loc="upper right")
    ax = axes[3]
    limits = dict(zip(st.channel_map, st.limits, strict=True))
    for k, a in enumerate("xyz"):
        lim = limits[f"alpha_{a}"]
        ax.plot(
            ti, imu[f"alpha_{a}"].to_numpy(), lw=0.7, color=OKABE_ITO[k], label=f"about base_link {a} (limit {lim:g})"
        )
        ax.axhline(lim, color=OKABE_ITO[k], ls=":", lw=0.7)
        ax.axhline(-lim, color=OKABE_ITO[k], ls=":", lw=0.7)
    ax.set_ylabel("angular acc. (rad/s^2)")
    ax.set_xlabel("time since the run's first IMU sample (s)")
    ax.legend(fontsize=6, loc="upper right")
    _save(fig, path)
    return f"{p.stem}: DSE, channels against their Table II limits, attitude, angular accelerations"


def _per_run(
    runs: list[tuple[Path, dict[str, str]]], cat: pl.DataFrame, config: Config
) -> list[tuple[Path, dict[str, str]]]:
    """The runs shown one by one: every field run, simulated runs that failed or came near the
    critical DSE, and the first few simulated others."""
    crit = config.stability.dse_critical
    dse = (
        dict(zip(cat["run_id"].to_list(), cat["dse_max"].to_list(), strict=True))
        if cat.height and "dse_max" in cat.columns
        else {}
    )
    field = [(p, m) for p, m in runs if m.get("source") == "field"]
    notable = [
        (p, m)
        for p, m in runs
        if m.get("source") == "sim" and (m.get("outcome") != "success" or (dse.get(p.stem) or 0) >= NEAR * crit)
    ]
    rest = [(p, m) for p, m in runs if m.get("source") == "sim" and (p, m) not in notable][:PER_RUN_SIM]
    return field + notable + rest


def write_report(campaign: str | Path, config: Config, name: str = "report") -> Path:
    """Write ``campaign/reports/<name>/`` and return its folder."""
    root = Path(local_campaign(campaign))
    runs = _runs(root) if (root / "runs").is_dir() else []
    if not runs:
        raise AnalysisError(f"{root}: the campaign has no runs to report on")
    out = root / "reports" / name
    with atomic_folder(out) as tmp:
        (tmp / "integrity").mkdir(parents=True)
        crit = config.stability.dse_critical
        figures: list[tuple[str, str]] = []
        sections: list[str] = [f"# Campaign report: {root.name}", ""]
        sim = [(p, m) for p, m in runs if m.get("source") == "sim"]
        field = [(p, m) for p, m in runs if m.get("source") == "field"]
        sections.append(f"{len(runs)} runs: {len(sim)} simulated, {len(field)} from the field.")
        cat = catalog.read(root) if (root / catalog.CATALOG).exists() else pl.DataFrame()
        simcat = cat.filter(pl.col("source") == "sim") if cat.height and "source" in cat.columns else pl.DataFrame()
        field_dse: dict[str, float] = {}
        tables: dict[str, Column] = {}
        for p, _ in field:
            try:
                tables[p.stem] = peaks(p, config)
                field_dse[p.stem] = float(tables[p.stem].values["DSE (max)"])
            except (AnalysisError, WorkbenchError) as err:
                sections += ["", f"{p.stem}: no Table VI ({err})"]
        _catalog_dse(root, field_dse)
        if simcat.height and "outcome" in simcat.columns:
            ok = int((simcat["outcome"] == "success").sum())
            sections += [
                "",
                "## Simulated runs",
                "",
                f"{ok} of {simcat.height} succeeded ({100 * ok / max(1, simcat.height):.1f}%).",
            ]
            figures.append(("success.png", _fig_success(simcat, tmp / "success.png")))
        if (simcat.height and "dse_max" in simcat.columns) or field_dse:
            figures.append(
                (
                    "dse.png",
                    _fig_dse(
                        simcat if "dse_max" in simcat.columns else pl.DataFrame(), field_dse, crit, tmp / "dse.png"
                    ),
                )
            )
        figures.append(("paths.png", _fig_paths(sim[:60] + field, tmp / "paths.png")))
        sections += _table_vi_section(tables)
        sections += _twin_sections(field, sim, config, tmp, figures)
        sections += _run_sections(root, _per_run(runs, cat, config), config, tmp, figures)
        sections += _index(root, runs, cat, tmp, field_dse)
        md = [*sections, "", "## Figures", ""] + [f"![{cap}]({fn})" for fn, cap in figures]
        (tmp / "report.md").write_text("\n".join(md) + "\n")
        (tmp / "report.html").write_text(_html(sections, figures, tmp))
    return out


def _table_vi_section(tables: dict[str, Column]) -> list[str]:
    """Table VI of the field runs side by side (nothing when no field run has one)."""
    if not tables:
        return []
    cols = list(tables.values())
    head = "| indicator | " + " | ".join(c.name for c in cols) + " |"
    table = [head, "|---|" + "---|" * len(cols)] + [
        f"| {label} | " + " | ".join(number(c.values[label], 2) for c in cols) + " |" for label in cols[0].values
    ]
    return ["", "## Table VI of the field runs", "", *table, "", f"Axes: {cols[0].axes}."]


def _twin_sections(
    field: list[tuple[Path, dict[str, str]]],
    sim: list[tuple[Path, dict[str, str]]],
    config: Config,
    tmp: Path,
    figures: list[tuple[str, str]],
) -> list[str]:
    """Each field run against the simulated run of its scenario, with a figure."""
    sections: list[str] = []
    for p, m in field:
        twin = next(
            (sp for sp, sm in sim if m.get("scenario") and sm.get("scenario", "").startswith(m["scenario"])), None
        )
        if twin is None:
            continue
        try:
            c = compare(twin, p, config)
        except AnalysisError as err:
            sections += ["", f"{p.stem} against {twin.stem}: {err}"]
            continue
        fn = f"compare-{p.stem}.png"
        figures.append((fn, _fig_compare(twin, p, tmp / fn)))
        paper = (
            f" The paper reports {c.paper_speed_are_pct}% and {c.paper_heading_max_error_deg} deg for its vehicle."
            if c.paper_speed_are_pct is not None
            else ""
        )
        sections += [
            "",
            f"### {p.stem} against {twin.stem}: {c.label}",
            "",
            f"Steady-state centre speed error {number(c.speed_are_pct, 2)}%, maximum heading error "
            f"{number(c.heading_max_error_deg, 2)} deg (speed from {c.speed_sources.field} on the run, "
            f"{c.speed_sources.sim} on the simulation).{paper}",
        ]
    return sections


def _run_sections(
    root: Path, chosen: list[tuple[Path, dict[str, str]]], config: Config, tmp: Path, figures: list[tuple[str, str]]
) -> list[str]:
    crit = config.stability.dse_critical
    sections = ["", "## Runs one by one", ""]
    sections.append(
        f"Every field run; simulated runs that failed or passed {NEAR:.0%} of the critical DSE, and up to "
        f"{PER_RUN_SIM} others. The DSE is the analysis' (offline, from the IMU)."
    )
    for p, m in chosen:
        sections += ["", f"### {p.stem}", ""]
        try:
            frame, info = stability_series(p, config)
        except (AnalysisError, WorkbenchError) as err:
            sections.append(f"No DSE: {err}")
            continue
        dmax = float(np.nanmax(frame["dse"].to_numpy()))
        what = "field run" if m.get("source") == "field" else f"simulated, {m.get('outcome') or 'no outcome'}"
        sections += _ingest_lines(p)
        if m.get("source") == "field":
            sections += _motion_lines(p, config)
        sections.append(
            f"{what}; DSE max {number(dmax, 2)} "
            f"({number(100 * dmax / crit, 0)}% of critical {crit:.2f}); slope {number(info.slope_deg, 1)} deg "
            f"from {info.slope_source}."
        )
        ev = dse_events(frame, crit)
        if ev:
            sections += ["", "| event | start (s) | duration (s) | peak DSE |", "|---|---|---|---|"]
            sections += [
                f"| {e['event']} | {e['start_s']:.2f} | {e['duration_s']:.2f} | {e['peak']:.2f} |" for e in ev[:20]
            ]
        else:
            sections.append(f"The DSE stayed below {NEAR:.0%} of critical.")
        fn = f"run-{p.stem}.png"
        try:
            figures.append((fn, _fig_run(p, frame, config, tmp / fn)))
        except (AnalysisError, WorkbenchError) as err:
            sections.append(f"No figure: {err}")
    return sections


def _motion_lines(p: Path, config: Config) -> list[str]:
    """A field run's motion by its own sensors: speed (GNSS velocity where there is no odometry)
    and the IMU's heading against a second heading source."""
    try:
        fm = field_motion(p, config)
    except (AnalysisError, WorkbenchError) as err:
        return [f"Motion: not measured ({err}).", ""]
    out = []
    if fm.speed_source is not None and fm.speed_max_m_s is not None:
        out.append(
            f"Motion from {fm.speed_source}: speed max {fm.speed_max_m_s:.2f} m/s, median {fm.speed_median_m_s:.2f} m/s, "
            f"moving (> 0.05 m/s) {100 * (fm.moving_fraction or 0):.0f}% of the time, {fm.distance_m:.1f} m in all."
        )
    else:
        out.append("Motion: no speed source (no /odom, /tracks/state or GNSS).")
    if fm.heading_source is not None:
        out.append(
            f"Heading: the IMU's yaw against {fm.heading_source} ({fm.heading_samples} samples): offset "
            f"{fm.heading_offset_deg:+.1f} deg, then {fm.heading_rms_deg:.1f} deg RMS apart."
        )
    return [*out, ""]


def _ingest_lines(p: Path) -> list[str]:
    """How a field run's IMU reached base_link and what its ingest warned of (integrity report)."""
    out = []
    for rep in integrity_reports(run_integrity(p)):
        m = rep.get("mounting")
        if isinstance(m, dict) and "accel_convention" in m:
            out.append(
                f"IMU as ingested: accelerometer {m['accel_convention']} ({m['accel_how']}); frames {m['frames']}; "
                f"gyro z {m['gyro_z']}; orientation {m['orientation']}; mounting rotation "
                f"{m['applied'] or 'none (within 10 deg of level)'}."
            )
            out.append("")
        for w in rep.get("warnings", []):
            out += [f"**Warning:** {w}", ""]
    return out


def _index(
    root: Path, runs: list[tuple[Path, dict[str, str]]], cat: pl.DataFrame, tmp: Path, field_dse: dict[str, float]
) -> list[str]:
    """Every run with links to its rerun recording and its integrity report (copied beside); a field
    run's DSE maximum is the offline one where the catalogue has none."""
    dse = (
        dict(zip(cat["run_id"].to_list(), cat["dse_max"].to_list(), strict=True))
        if cat.height and "dse_max" in cat.columns
        else {}
    )
    dse = {**field_dse, **{k: v for k, v in dse.items() if v is not None}}
    lines = [
        "",
        "## Index of runs",
        "",
        "| run | source | scenario | outcome | DSE max | recording | integrity report |",
        "|---|---|---|---|---|---|---|",
    ]
    for p, m in runs:
        rrd = root / "recordings" / f"{p.stem}.rrd"
        rec = f"[{rrd.name}](../../recordings/{rrd.name})" if rrd.exists() else f"`workbench view {p}`"
        with LogReader(p) as r:
            report = r.attachments().get(ATTACHMENT_INTEGRITY)
        integ = "-"
        if report:
            (tmp / "integrity" / f"{p.stem}.json").write_bytes(report)
            integ = f"[{p.stem}.json](integrity/{p.stem}.json)"
        v = dse.get(p.stem)
        lines.append(
            f"| {p.stem} | {m.get('source', '')} | {m.get('scenario', '')} | {m.get('outcome', '') or '-'} | "
            f"{number(float(v), 2) if v is not None else '-'} | {rec} | {integ} |"
        )
    return lines


def _catalog_dse(root: Path, dse_max: dict[str, float]) -> None:
    """Fill the DSE maximum of field runs into the campaign catalogue (where it has none)."""
    if not (root / catalog.CATALOG).exists() or not dse_max:
        return
    df = catalog.read(root)
    if "run_id" not in df.columns:
        return
    have = dict(
        zip(
            df["run_id"].to_list(),
            df["dse_max"].to_list() if "dse_max" in df.columns else [None] * df.height,
            strict=True,
        )
    )
    rows = [
        {**df.filter(pl.col("run_id") == r).row(0, named=True), "dse_max": v}
        for r, v in dse_max.items()
        if r in have and have[r] is None and math.isfinite(v)
    ]
    if rows:
        catalog.merge(root, rows)


_LINK = __import__("re").compile(r"\[([^\]]+)\]\(([^)]+)\)|`([^`]+)`")


def _inline(text: str) -> str:
    """Markdown links and code of a table cell or line as HTML (everything else escaped)."""
    out, pos = [], 0
    for m in _LINK.finditer(text):
        out.append(html.escape(text[pos : m.start()]))
        if m.group(3) is not None:
            out.append(f"<code>{html.escape(m.group(3))}</code>")
        else:
            out.append(f'<a href="{html.escape(m.group(2))}">{html.escape(m.group(1))}</a>')
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)


def _html(sections: list[str], figures: list[tuple[str, str]], folder: Path) -> str:
    body: list[str] = []
    table: list[str] = []
    placed = {fn for fn, _ in figures if fn.startswith("run-")}
    for line in sections:
        if line.startswith("|"):
            if set(line) <= {"|", "-"}:
                continue
            cells = [_inline(c.strip()) for c in line.strip("|").split("|")]
            tag = "th" if not table else "td"
            table.append("<tr>" + "".join(f"<{tag}>{c}</{tag}>" for c in cells) + "</tr>")
            continue
        if table:
            body.append("<table>" + "".join(table) + "</table>")
            table = []
        if line.startswith("### "):
            body.append(f"<h3>{html.escape(line[4:])}</h3>")
            fn = f"run-{line[4:]}.png"
            if fn in placed:
                body.append(_img(folder, fn, next(c for f, c in figures if f == fn)))
        elif line.startswith("## "):
            body.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("# "):
            body.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line:
            body.append(f"<p>{_inline(line)}</p>")
    if table:
        body.append("<table>" + "".join(table) + "</table>")
    body.append("<h2>Campaign figures</h2>")
    body.extend(_img(folder, fn, cap) for fn, cap in figures if fn not in placed)
    script = (
        "<script>window.addEventListener('load',function(){var n=0;"
        "document.querySelectorAll('img').forEach(function(i){if(i.complete&&i.naturalWidth>0){n++;}});"
        "document.body.setAttribute('data-images-loaded',n);"
        "document.body.setAttribute('data-images-total',document.querySelectorAll('img').length);});</script>"
    )
    style = (
        "<style>body{font-family:sans-serif;max-width:64em;margin:2em auto}td,th{border:1px solid #ccc;"
        "padding:2px 6px}th{background:#eee}img{max-width:100%}figcaption{font-size:90%;color:#444}</style>"
    )
    return f"<!doctype html><html><head><meta charset='utf-8'><title>report</title>{style}</head><body>{''.join(body)}{script}</body></html>\n"


def _img(folder: Path, fn: str, cap: str) -> str:
    data = base64.b64encode((folder / fn).read_bytes()).decode()
    return f'<figure><img alt="{html.escape(cap)}" src="data:image/png;base64,{data}"><figcaption>{html.escape(cap)}</figcaption></figure>'


@dataclass(frozen=True)
class ReportFiles:
    """What ``write_report`` wrote: the report as Markdown and HTML, its figures and the
    integrity reports of the campaign's field runs (file names in the report's folder)."""

    report_md: str
    report_html: str
    figures: tuple[str, ...]
    integrity_reports: tuple[str, ...]


def report_summary(folder: Path) -> ReportFiles:
    return ReportFiles(
        str(folder / "report.md"),
        str(folder / "report.html"),
        tuple(sorted(p.name for p in folder.glob("*.png"))),
        tuple(sorted(p.name for p in (folder / "integrity").glob("*.json"))),
    )
