"""The campaign report: ``report.md`` and a self-contained ``report.html`` with PNG figures.

Figures: success by condition and slope kind, DSE maxima against the critical 7.26, Table VI of
the field runs, each field run against its simulated twin (speed and heading), trajectories.
The HTML embeds the PNGs (base64) and marks, once loaded, how many images decoded
(``data-images-loaded`` on ``<body>``) so that a browser test can check every figure.
"""

from __future__ import annotations

import base64
import html
import os
import shutil
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import polars as pl

from analysis.compare import compare
from analysis.frames import AnalysisError, topic_frame
from analysis.peaks import ROWS, peaks
from workbench.core import catalog
from workbench.core.config import Config
from workbench.core.logfile import LogReader

KINDS = ("flat", "uphill", "downhill", "cross")


def _runs(root: Path) -> list[tuple[Path, dict[str, str]]]:
    out = []
    for p in sorted((root / "runs").glob("*.mcap")):
        with LogReader(p) as r:
            out.append((p, r.metadata().get("run", {})))
    return out


def _fig_success(cat: pl.DataFrame, path: Path) -> str:
    conds = sorted({int(c) for c in cat["condition"].to_list()})
    grid = np.full((len(conds), len(KINDS)), np.nan)
    for i, c in enumerate(conds):
        for j, k in enumerate(KINDS):
            sel = cat.filter((pl.col("condition") == c) & (pl.col("slope_kind") == k))
            if sel.height:
                grid[i, j] = float(np.mean(sel["outcome"].to_numpy() == "success")) * 100
    fig, ax = plt.subplots(figsize=(5, 6))
    im = ax.imshow(grid, vmin=0, vmax=100, cmap="RdYlGn", aspect="auto")
    ax.set_xticks(range(len(KINDS)), KINDS)
    ax.set_yticks(range(len(conds)), [str(c) for c in conds])
    ax.set_ylabel("Table I condition")
    ax.set_title("success rate (%) by condition and slope kind")
    for i in range(len(conds)):
        for j in range(len(KINDS)):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:.0f}", ha="center", va="center", fontsize=8)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return "Success rate by Table I condition and slope kind"


def _fig_dse(cat: pl.DataFrame, crit: float, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for k in KINDS:
        v = cat.filter(pl.col("slope_kind") == k)["dse_max"].to_numpy()
        if v.size:
            ax.hist(v, bins=30, alpha=0.6, label=k)
    ax.axvline(crit, color="red", linestyle="--", label=f"critical {crit:.2f}")
    ax.set_xlabel("DSE maximum of a run")
    ax.set_ylabel("runs")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return "Distribution of the runs' DSE maxima against the critical value"


def _fig_compare(sim: Path, field: Path, path: Path) -> str:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(7, 4.5))
    for p, label in ((sim, "virtual"), (field, "real")):
        tr = topic_frame(p, "/tracks/state")
        vel = np.asarray(np.stack(tr["velocity"].to_list()), dtype=float).reshape(tr.height, -1)
        t = (tr["log_time"].to_numpy() - int(tr["log_time"][0])) / 1e9
        axes[0].plot(t, vel.mean(axis=1), label=label)
        imu = topic_frame(p, "/imu")
        x, y, z, w = (imu[f"orientation.{a}"].to_numpy() for a in "xyzw")
        yaw = np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
        ti = (imu["log_time"].to_numpy() - int(imu["log_time"][0])) / 1e9
        axes[1].plot(ti, np.degrees(yaw - yaw[0]), label=label)
    axes[0].set_ylabel("drive-wheel speed (rad/s)")
    axes[1].set_ylabel("heading change (deg)")
    axes[1].set_xlabel("time since start (s)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return f"Virtual vs real: {sim.stem} and {field.stem}"


def _fig_paths(runs: list[Path], path: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 4))
    for p in runs:
        od = topic_frame(p, "/odom")
        ax.plot(od["pose.pose.position.x"].to_numpy(), od["pose.pose.position.y"].to_numpy(), lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"trajectories of {len(runs)} runs")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return "Trajectories (top view)"


def _catalog_dse(root: Path, dse_max: dict[str, float]) -> None:
    """Fill the DSE maximum of field runs into the campaign catalogue (rebuilt atomically)."""
    if not (root / catalog.CATALOG).exists() or not dse_max:
        return
    df = catalog.read(root)
    if "run_id" not in df.columns:
        return
    known = set(df["run_id"].to_list())
    old = {
        r: v
        for r, v in zip(
            df["run_id"].to_list(),
            df["dse_max"].to_list() if "dse_max" in df.columns else [None] * df.height,
            strict=True,
        )
    }
    rows = [{"run_id": r, "dse_max": v} for r, v in dse_max.items() if r in known and old.get(r) is None]
    if rows:
        catalog.merge(root, [{**df.filter(pl.col("run_id") == r["run_id"]).row(0, named=True), **r} for r in rows])


def write_report(campaign: str | Path, config: Config, name: str = "report") -> Path:
    """Write ``campaign/reports/<name>/`` and return its folder."""
    root = Path(campaign)
    runs = _runs(root) if (root / "runs").is_dir() else []
    if not runs:
        raise AnalysisError(f"{root}: the campaign has no runs to report on")
    out = root / "reports" / name
    tmp = out.with_name(f".{name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    figures: list[tuple[str, str]] = []
    sections: list[str] = [f"# Campaign report: {root.name}", "", f"{len(runs)} runs."]
    try:
        sim = [(p, m) for p, m in runs if m.get("source") == "sim"]
        field = [(p, m) for p, m in runs if m.get("source") == "field"]
        cat = catalog.read(root) if (root / catalog.CATALOG).exists() else pl.DataFrame()
        if cat.height and "outcome" in cat.columns:
            simcat = cat.filter(pl.col("source") == "sim") if "source" in cat.columns else cat
            ok = int((simcat["outcome"] == "success").sum())
            sections += [
                "",
                "## Simulated runs",
                "",
                f"{ok} of {simcat.height} succeeded ({100 * ok / max(1, simcat.height):.1f}%).",
            ]
            figures.append(("success.png", _fig_success(simcat, tmp / "success.png")))
            if "dse_max" in simcat.columns:
                figures.append(("dse.png", _fig_dse(simcat, config.stability.dse_critical, tmp / "dse.png")))
        if sim:
            figures.append(("paths.png", _fig_paths([p for p, _ in sim[:60]], tmp / "paths.png")))
        if field:
            cols = [peaks(p, config) for p, _ in field]
            _catalog_dse(
                root, {m.get("run_id", p.stem): c["values"]["DSE (max)"] for (p, m), c in zip(field, cols, strict=True)}
            )
            head = "| indicator | " + " | ".join(Path(c["run"]).stem for c in cols) + " |"
            table = [head, "|---|" + "---|" * len(cols)] + [
                f"| {label} | " + " | ".join(f"{c['values'][label]:.2f}" for c in cols) + " |" for label, _ in ROWS
            ]
            sections += ["", "## Table VI of the field runs", "", *table, "", f"Axes: {cols[0]['axes']}."]
            for p, m in field:
                twin = next(
                    (sp for sp, sm in sim if m.get("scenario") and sm.get("scenario", "").startswith(m["scenario"])),
                    None,
                )
                if twin is None:
                    continue
                c = compare(twin, p, config)
                fn = f"compare-{p.stem}.png"
                figures.append((fn, _fig_compare(twin, p, tmp / fn)))
                sections += [
                    "",
                    f"### {p.stem} against {twin.stem}",
                    "",
                    f"Steady-state centre speed error {c['speed_are_pct']:.2f}% (paper 6.5%); maximum heading error {c['heading_max_error_deg']:.2f} deg (paper 2 deg).",
                ]
        md = [*sections, "", "## Figures", ""] + [f"![{cap}]({fn})" for fn, cap in figures]
        (tmp / "report.md").write_text("\n".join(md) + "\n")
        (tmp / "report.html").write_text(_html(sections, figures, tmp))
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def _html(sections: list[str], figures: list[tuple[str, str]], folder: Path) -> str:
    body: list[str] = []
    table: list[str] = []
    for line in sections:
        if line.startswith("|"):
            if set(line) <= {"|", "-"}:
                continue
            cells = [html.escape(c.strip()) for c in line.strip("|").split("|")]
            table.append("<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>")
            continue
        if table:
            body.append("<table>" + "".join(table) + "</table>")
            table = []
        if line.startswith("### "):
            body.append(f"<h3>{html.escape(line[4:])}</h3>")
        elif line.startswith("## "):
            body.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("# "):
            body.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line:
            body.append(f"<p>{html.escape(line)}</p>")
    if table:
        body.append("<table>" + "".join(table) + "</table>")
    for fn, cap in figures:
        data = base64.b64encode((folder / fn).read_bytes()).decode()
        body.append(
            f'<figure><img alt="{html.escape(cap)}" src="data:image/png;base64,{data}"><figcaption>{html.escape(cap)}</figcaption></figure>'
        )
    script = (
        "<script>window.addEventListener('load',function(){var n=0;"
        "document.querySelectorAll('img').forEach(function(i){if(i.complete&&i.naturalWidth>0){n++;}});"
        "document.body.setAttribute('data-images-loaded',n);"
        "document.body.setAttribute('data-images-total',document.querySelectorAll('img').length);});</script>"
    )
    style = "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto}td{border:1px solid #ccc;padding:2px 6px}img{max-width:100%}</style>"
    return f"<!doctype html><html><head><meta charset='utf-8'><title>report</title>{style}</head><body>{''.join(body)}{script}</body></html>\n"


def summary(folder: Path) -> dict[str, Any]:
    return {
        "report_md": str(folder / "report.md"),
        "report_html": str(folder / "report.html"),
        "figures": sorted(p.name for p in folder.glob("*.png")),
    }
