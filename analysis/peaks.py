"""The paper's Table VI for a run: slope, signed peak angular accelerations and accelerations, DSE max.

Axis naming is the paper's (docs/spec.md section 4), through ``[stability] channel_map``, the same
mapping the DSE uses: paper x is base_link y (lateral), y is base_link x (forward), z is z; and
"around x" is the heading (yaw, about base_link z), "around y" roll (about x), "around z" pitch
(about y), as the paper's own text for experiment 3 reads its Table VI ("yaw -12.1, roll 11.8").
A signed peak is the sample of largest magnitude, with its sign. Accelerations are specific force
in g (gravity included, as in the paper). The slope is signed as Table VI signs it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from analysis.derived import with_derivatives
from analysis.stability import counted, dse_values, run_warnings, series_imu
from workbench.core.config import TABLE_VI, Config, G, paper_axes
from workbench.core.plausibility import MAX_REST_TILT_DEG
from workbench.core.plots import pyplot, save_figure

ROW_CHANNELS = tuple(TABLE_VI)  # Table VI's rows in the paper's order, by the paper's channel
# What a run is judged by against Table VI (issue 15): the three angular accelerations, vertical g
# and the DSE; lateral and forward g are shown beside them, not counted.
JUDGED = ("a_rx", "a_ry", "a_rz", "a_z", "dse_max")
BAND = 0.25  # "within 25%": [0.75 x the smallest, 1.25 x the largest] of the three magnitudes
# A run is one of the paper's experiments when its signed slope is this close to the
# experiment's (Table VI: 9, -7 and -6 deg); the others are judged against the band only.
EXPERIMENT_SLOPE_TOL_DEG = 0.5


def rows(config: Config) -> list[tuple[str, str]]:
    """Table VI's rows (label, source) in the paper's order, from the config's axis mapping."""
    ax = {ch: (src, words) for ch, src, words in paper_axes(config.stability)}
    out = []
    for ch in ROW_CHANNELS:
        if ch in ax:
            src, words = ax[ch]
            axis = ch[-1]
            label = (
                f"around the {axis}-axis ({words}) (rad/s^2)" if ch.startswith("a_r") else f"{axis}-axis ({words}) (g)"
            )
            out.append((label, src))
        else:
            out.append(({"slope_deg": "slope angle (deg)", "dse_max": "DSE (max)"}[ch], ch))
    return out


@dataclass(frozen=True)
class Column:
    """Table VI's column for one run (``peaks``): each row label's value (signed peaks in g and
    rad/s^2, the slope in deg, the DSE's maximum), where the slope came from, the axis mapping
    and the run's warnings."""

    run: str
    values: dict[str, float]
    slope_source: str = ""
    axes: str = ""
    warnings: tuple[str, ...] = ()

    @property
    def name(self) -> str:
        return Path(self.run).stem

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def labels_by_channel(config: Config) -> dict[str, str]:
    """Each Table VI channel's row label."""
    return dict(zip(ROW_CHANNELS, [label for label, _ in rows(config)], strict=True))


def _magnitudes(cols: list[Column], label: str) -> np.ndarray:
    return np.array([abs(c.values[label]) for c in cols], dtype=np.float64)


def mapping_note(config: Config) -> str:
    return "; ".join(f"paper {ch} = base_link {src} ({words})" for ch, src, words in paper_axes(config.stability))


def _signed_peak(v: np.ndarray) -> float:
    v = v[np.isfinite(v)]
    return float(v[np.argmax(np.abs(v))]) if v.size else float("nan")


def peaks(path: str | Path, config: Config) -> Column:
    """Table VI's column for one run."""
    imu, info = series_imu(path, config)
    imu = with_derivatives(imu, config.analysis, jerk=False)
    dse = dse_values(imu, config, info.slope_deg)  # a slice of rows at a time: no per-sample frame
    info = counted(path, info, int((~np.isnan(dse)).sum()))
    dse_max = float(np.nanmax(dse))
    del dse
    vals = {
        "slope_deg": round(info.slope_deg, 2),
        "alpha_x": _signed_peak(imu["alpha_x"].to_numpy()),
        "alpha_y": _signed_peak(imu["alpha_y"].to_numpy()),
        "alpha_z": _signed_peak(imu["alpha_z"].to_numpy()),
        "accel_x": _signed_peak(imu["linear_acceleration.x"].to_numpy() / G),
        "accel_y": _signed_peak(imu["linear_acceleration.y"].to_numpy() / G),
        "accel_z": _signed_peak(imu["linear_acceleration.z"].to_numpy() / G),
        "dse_max": dse_max,
    }
    warnings = run_warnings(path)
    if abs(vals["slope_deg"]) > MAX_REST_TILT_DEG:
        warnings.append(
            f"the slope from {info.slope_source} is {vals['slope_deg']:.1f} deg: no ground vehicle drives there; "
            "check the IMU's mounting and conventions (workbench ingest --imu-mount, --accel-convention)"
        )
    return Column(
        str(path),
        {label: vals[key] for label, key in rows(config)},
        info.slope_source,
        mapping_note(config),
        tuple(warnings),
    )


@dataclass(frozen=True)
class BandRow:
    """One indicator of the runs against the paper's pooled band (``against_paper``)."""

    indicator: str
    paper: tuple[float, float, float]
    band: tuple[float, float]
    median: float
    min: float
    max: float
    inside: int
    judged: bool
    runs_inside: tuple[str, ...]


@dataclass(frozen=True)
class OwnRow:
    """One indicator of an experiment's runs against that experiment's own Table VI value."""

    indicator: str
    channel: str
    paper: float
    median: float
    ratio: float
    within: bool
    judged: bool
    same_sign: int


@dataclass(frozen=True)
class Experiment:
    experiment: int
    slope_deg: float
    runs: int
    rows: tuple[OwnRow, ...]


@dataclass(frozen=True)
class PerExperiment:
    """The runs judged experiment by experiment (``per_experiment``)."""

    experiments: tuple[Experiment, ...]
    within_own: int
    judged_own: int
    dse_medians: tuple[float, ...]
    dse_rises: bool
    dse_rise_pct: float | None  # experiment 1 to 3, against the paper's 3.11 to 5.63 (+81%)
    paper_dse_rise_pct: float


@dataclass(frozen=True)
class PaperComparison:
    """Runs' Table VI columns beside the paper's (``against_paper``): the pooled band and, per
    experiment, each one's own values."""

    runs: int
    rows: tuple[BandRow, ...]
    all_judged_inside: int
    band: float
    own: PerExperiment

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        own = out.pop("own")
        return {**out, **own}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PaperComparison:
        """Back from ``to_json`` (a result file; a value JSON could not hold is None there)."""
        own = PerExperiment(
            tuple(
                Experiment(e["experiment"], e["slope_deg"], e["runs"], tuple(OwnRow(**r) for r in e["rows"]))
                for e in d["experiments"]
            ),
            d["within_own"],
            d["judged_own"],
            tuple(d["dse_medians"]),
            d["dse_rises"],
            d["dse_rise_pct"],
            d["paper_dse_rise_pct"],
        )
        rows = tuple(
            BandRow(
                **{**r, "paper": tuple(r["paper"]), "band": tuple(r["band"]), "runs_inside": tuple(r["runs_inside"])}
            )
            for r in d["rows"]
        )
        return cls(d["runs"], rows, d["all_judged_inside"], d["band"], own)


def paper_band(channel: str) -> tuple[float, float]:
    """Table VI's range of magnitudes for a channel, widened by ``BAND`` either side."""
    mags = [abs(v) for v in TABLE_VI[channel]]
    return (1.0 - BAND) * min(mags), (1.0 + BAND) * max(mags)


def against_paper(cols: list[Column], config: Config) -> PaperComparison:
    """Runs' Table VI columns beside the paper's: per indicator the paper's three values, the
    band, the runs' magnitudes (median, min, max) and how many runs fall inside; and how many
    runs have every judged indicator inside."""
    out_rows = []
    inside_all = np.ones(len(cols), dtype=bool)
    for ch, label in labels_by_channel(config).items():
        if ch == "slope_deg":
            continue
        lo, hi = paper_band(ch)
        mags = _magnitudes(cols, label)
        ok = (mags >= lo) & (mags <= hi)  # NaN (not computable) is outside
        if ch in JUDGED:
            inside_all &= ok
        some = bool(np.isfinite(mags).any())
        out_rows.append(
            BandRow(
                indicator=label,
                paper=TABLE_VI[ch],
                band=(lo, hi),
                median=float(np.nanmedian(mags)) if some else float("nan"),
                min=float(np.nanmin(mags)) if some else float("nan"),
                max=float(np.nanmax(mags)) if some else float("nan"),
                inside=int(ok.sum()),
                judged=ch in JUDGED,
                runs_inside=tuple(c.name for c, k in zip(cols, ok, strict=True) if k),
            )
        )
    return PaperComparison(len(cols), tuple(out_rows), int(inside_all.sum()), BAND, per_experiment(cols, config))


def experiment_of(col: Column, config: Config) -> int | None:
    """The Table VI experiment (1-3) whose slope this run's signed slope is, or None."""
    slope = col.values[labels_by_channel(config)["slope_deg"]]
    for k, paper in enumerate(TABLE_VI["slope_deg"], start=1):
        if math.isfinite(slope) and abs(slope - paper) <= EXPERIMENT_SLOPE_TOL_DEG:
            return k
    return None


def per_experiment(cols: list[Column], config: Config) -> PerExperiment:
    """Each experiment's runs against that experiment's own Table VI column: per indicator the
    runs' median magnitude, its ratio to the paper's, whether it is within ``BAND`` of it, and
    how many runs peak with the paper's sign; the counted values within (of 5 per experiment
    present) and whether the DSE medians rise from experiment 1 to 3 as the paper's do."""
    labels = labels_by_channel(config)
    groups: dict[int, list[Column]] = {}
    for c in cols:
        k = experiment_of(c, config)
        if k is not None:
            groups.setdefault(k, []).append(c)
    experiments: list[Experiment] = []
    for k in sorted(groups):
        runs = groups[k]
        out = []
        for ch, label in labels.items():
            if ch == "slope_deg":
                continue
            paper = TABLE_VI[ch][k - 1]
            signed = np.array([c.values[label] for c in runs], dtype=np.float64)
            med = float(np.nanmedian(np.abs(signed))) if np.isfinite(signed).any() else float("nan")
            ratio = med / abs(paper)
            out.append(
                OwnRow(
                    indicator=label,
                    channel=ch,
                    paper=paper,
                    median=med,
                    ratio=ratio,
                    within=bool(abs(ratio - 1.0) <= BAND),
                    judged=ch in JUDGED,
                    same_sign=int((np.sign(signed) == math.copysign(1.0, paper)).sum()),
                )
            )
        experiments.append(Experiment(k, TABLE_VI["slope_deg"][k - 1], len(runs), tuple(out)))
    dse = [next(r.median for r in e.rows if r.channel == "dse_max") for e in experiments]
    return PerExperiment(
        experiments=tuple(experiments),
        within_own=sum(r.within for e in experiments for r in e.rows if r.judged),
        judged_own=sum(r.judged for e in experiments for r in e.rows),
        dse_medians=tuple(dse),
        dse_rises=len(dse) == 3 and dse[0] < dse[1] < dse[2],
        dse_rise_pct=100.0 * (dse[2] / dse[0] - 1.0) if len(dse) == 3 else None,
        paper_dse_rise_pct=100.0 * (TABLE_VI["dse_max"][2] / TABLE_VI["dse_max"][0] - 1.0),
    )


def paper_rows(cmp: PaperComparison) -> list[dict[str, str]]:
    """The comparison's rows as text, for a table (plain or markdown)."""
    n = cmp.runs
    return [
        {
            "indicator": r.indicator,
            "paper 1 / 2 / 3": " / ".join(number(v, 2) for v in r.paper),
            f"within {BAND:.0%}": f"{number(r.band[0], 2)}-{number(r.band[1], 2)}",
            "runs: median [min-max]": f"{number(r.median, 2)} [{number(r.min, 2)}-{number(r.max, 2)}]",
            "inside": f"{r.inside}/{n}" + ("" if r.judged else " (not counted)"),
        }
        for r in cmp.rows
    ]


def experiment_rows(cmp: PaperComparison) -> list[dict[str, str]]:
    """The per-experiment comparison as text: one row per indicator, a column per experiment
    (the runs' median magnitude against the paper's signed value, and the runs with its sign)."""
    exps = cmp.own.experiments
    if not exps:
        return []
    out = []
    for i, r0 in enumerate(exps[0].rows):
        row = {"indicator": r0.indicator + ("" if r0.judged else " (not counted)")}
        for e in exps:
            r = e.rows[i]
            mark = "yes" if r.within else "no"
            row[f"exp {e.experiment} ({e.runs} runs)"] = (
                f"{number(r.median, 2)} vs {number(r.paper, 2)} = {number(r.ratio, 2)}x {mark}; "
                f"sign {r.same_sign}/{e.runs}"
            )
        out.append(row)
    return out


def paper_summary(cmp: PaperComparison) -> str:
    text = f"Runs with every counted indicator inside the band: {cmp.all_judged_inside}/{cmp.runs}."
    own = cmp.own
    if own.experiments:
        dse = ", ".join(number(v, 2) for v in own.dse_medians)
        paper = ", ".join(number(v, 2) for v in TABLE_VI["dse_max"])
        rise = own.dse_rise_pct
        how = (
            ""
            if rise is None
            else f", {rise:+.0f}% from experiment 1 to 3 against the paper's {own.paper_dse_rise_pct:+.0f}%"
        )
        text += (
            f" Per experiment (median within {BAND:.0%} of its own Table VI value): "
            f"{own.within_own}/{own.judged_own} counted values; DSE medians {dse} "
            f"({'rising' if own.dse_rises else 'not rising'}{how}; the paper's {paper})."
        )
    return text


def paper_md(cmp: PaperComparison) -> str:
    """The comparison as a markdown table."""
    rows_ = paper_rows(cmp)
    head = list(rows_[0])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r[k] for k in head) + " |" for r in rows_]
    per = experiment_rows(cmp)
    if per:
        head = list(per[0])
        lines += ["", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r[k] for k in head) + " |" for r in per]
    return "\n".join([*lines, "", paper_summary(cmp)])


PLOT_FORMATS = ("png", "svg", "pdf")


def paper_plot(cols: list[Column], config: Config, path: str | Path) -> Path:
    """One panel per judged indicator: each run's magnitude (a dot), the paper's three
    experiments (numbered), and the within-25% band shaded; written through a temporary name,
    in the format the name's suffix says (one of ``PLOT_FORMATS``)."""
    plt = pyplot()
    labels = labels_by_channel(config)
    fig, axes = plt.subplots(1, len(JUDGED), figsize=(3.0 * len(JUDGED), 3.6))
    rng = np.random.default_rng(0)  # horizontal jitter of the dots only
    for ax, ch in zip(axes, JUDGED, strict=True):
        lo, hi = paper_band(ch)
        mags = _magnitudes(cols, labels[ch])
        ax.axhspan(lo, hi, color="#009E73", alpha=0.15, label="Table VI +-25%")
        ax.scatter(rng.uniform(-0.25, 0.25, mags.size), mags, s=14, color="#0072B2", label=f"runs ({mags.size})")
        for k, v in enumerate(TABLE_VI[ch], start=1):
            x = 0.25 + 0.1 * k  # side by side: experiments 2 and 3 have nearly the same yaw
            ax.plot([x], [abs(v)], marker=f"${k}$", markersize=9, color="#D55E00", linestyle="none")
        inside = int(((mags >= lo) & (mags <= hi)).sum())
        name, unit = labels[ch].rsplit(" (", 1)
        ax.set_title(f"{name}\n{inside}/{mags.size} inside", fontsize=9)
        ax.set_ylabel(f"magnitude ({unit}" if ch != "dse_max" else "DSE (max)", fontsize=8)
        ax.set_xticks([])
        ax.set_xlim(-0.6, 0.7)
        ax.set_ylim(bottom=0.0)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.suptitle("Peaks of the runs against the paper's Table VI (numbers: its experiments 1-3)", fontsize=10)
    return save_figure(fig, path, dpi=150)


def number(v: float | None, digits: int) -> str:
    """``v`` with ``digits`` decimals: never "-0.00", and "n/a" where a value could not be computed."""
    if v is None:
        return "n/a"
    if not math.isfinite(v):
        return "n/a" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    text = f"{v:.{digits}f}"
    return f"{0:.{digits}f}" if float(text) == 0 else text


def table_md(cols: list[Column]) -> str:
    head = "| indicator | " + " | ".join(c.name for c in cols) + " |"
    sep = "|---|" + "---|" * len(cols)
    body = [f"| {label} | " + " | ".join(number(c.values[label], 2) for c in cols) + " |" for label in cols[0].values]
    return "\n".join([head, sep, *body, "", f"Axes: {cols[0].axes}."])


def table_csv(cols: list[Column]) -> str:
    lines = ["indicator," + ",".join(c.name for c in cols)]
    lines += [f"{label}," + ",".join(number(c.values[label], 4) for c in cols) for label in cols[0].values]
    return "\n".join(lines)
