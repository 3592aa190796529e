"""DSE over polars frames: Eq. (5) as expressions, both slope-factor modes, one flag per Table II
limit; the DSE time series of a run, and its events (each crossing of a limit or of the critical
DSE, with start, duration and peak)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import polars.selectors as cs

from analysis.derived import imu_window, slope_from_attitude, with_derivatives
from analysis.frames import AnalysisError, run_file, topic_frame
from workbench.core.config import DSE_CHANNELS, Config, G
from workbench.core.contract import ATTACHMENT_INTEGRITY
from workbench.core.doctor import integrity_warnings
from workbench.core.errors import WorkbenchError
from workbench.core.logfile import LogReader

ACCEL = {"x": "linear_acceleration.x", "y": "linear_acceleration.y", "z": "linear_acceleration.z"}
GYRO = {"x": "angular_velocity.x", "y": "angular_velocity.y", "z": "angular_velocity.z"}
IMU_FIELDS = ("orientation", "angular_velocity", "linear_acceleration")  # what the DSE reads of /imu


def channel_exprs(config: Config) -> list[pl.Expr]:
    """The six signed DSE channels in the paper's order and units, named a_x .. a_rz."""
    out = []
    for name, src in zip(DSE_CHANNELS, config.stability.channel_map, strict=True):
        kind, axis = src.split("_")
        expr = pl.col(ACCEL[axis]) / G if kind == "accel" else pl.col(f"alpha_{axis}")
        out.append(expr.alias(name))
    return out


def dse(imu: pl.DataFrame, config: Config, slope_deg: float | pl.Expr = 0.0) -> pl.DataFrame:
    """Per-sample DSE of an /imu frame (``log_time`` and the Imu fields).

    Columns: log_time, the six channels, ``dse_off`` (no slope factor), ``dse_literal``
    (times |beta| / beta_max), ``dse`` (the configured mode), ``exceeded`` and ``over_<limit>``.
    """
    st = config.stability
    base = _channels(imu, config, slope_deg, pl.col("log_time"))
    weighted, literal = _modes(config)
    out = base.with_columns(dse_off=weighted, dse_literal=literal)
    out = out.with_columns(dse=pl.col("dse_literal") if st.slope_factor == "literal" else pl.col("dse_off"))
    # polars orders NaN above every number: a flag is raised only on a value that exists.
    flags = [
        ((pl.col(n).abs() > lim) & pl.col(n).is_not_nan()).alias(f"over_{n}")
        for n, lim in zip(DSE_CHANNELS, st.limits, strict=True)
    ]
    return out.with_columns(
        *flags,
        exceeded=(pl.col("dse") > st.dse_critical) & pl.col("dse").is_not_nan(),
        over_beta=(pl.col("slope_deg").abs() > st.beta_max_deg) & pl.col("slope_deg").is_not_nan(),
    )


def _channels(imu: pl.DataFrame, config: Config, slope_deg: float | pl.Expr, *keep: pl.Expr) -> pl.DataFrame:
    """``keep``, the six channels and ``slope_deg`` of an /imu frame (its angular accelerations
    computed where it has none)."""
    if "alpha_x" not in imu.columns:
        imu = with_derivatives(imu, config.analysis, jerk=False)
    slope = slope_deg if isinstance(slope_deg, pl.Expr) else pl.lit(float(slope_deg))
    return imu.select(*keep, *channel_exprs(config), slope.alias("slope_deg"))


def _modes(config: Config) -> tuple[pl.Expr, pl.Expr]:
    """Eq. (5) over the channels ``a_x .. a_rz`` and ``slope_deg``: without and with the slope factor."""
    weighted = pl.sum_horizontal(
        [pl.col(n).abs() * w for n, w in zip(DSE_CHANNELS, config.stability.weights, strict=True)]
    )
    return weighted, weighted * (pl.col("slope_deg").abs() / config.vehicle.max_climb_deg)


DSE_SLICE_ROWS = 262_144  # rows of channels computed at once by dse_values


def dse_values(imu: pl.DataFrame, config: Config, slope_deg: float) -> np.ndarray:
    """``dse(imu, config, slope_deg)["dse"]``, computing that column alone and a slice of rows
    at a time (each sample's DSE is its own row's: a long log's channels are never all held at
    once; the window sensitivity needs only the peak, the viewer only the values)."""
    weighted, literal = _modes(config)
    mode = literal if config.stability.slope_factor == "literal" else weighted
    if "alpha_x" not in imu.columns:
        imu = with_derivatives(imu, config.analysis, jerk=False)
    out = np.empty(imu.height)
    for start in range(0, imu.height, DSE_SLICE_ROWS):
        part = _channels(imu.slice(start, DSE_SLICE_ROWS), config, slope_deg).select(mode)
        out[start : start + part.height] = part.to_series().to_numpy()
    return out


LIMIT_FLAGS = ("over_a_x", "over_a_y", "over_a_z", "over_a_rx", "over_a_ry", "over_a_rz", "over_beta", "exceeded")


def run_slope_deg(path: str | Path, imu: pl.DataFrame) -> tuple[float, str]:
    """The run's slope: the terrain truth of /stability when the run has it, else from attitude."""
    try:
        st = topic_frame(path, "/stability", fields=("slope_deg",))
        values = st["slope_deg"].to_numpy()
        if np.isfinite(values).any():
            return float(np.nanmedian(values)), "/stability (terrain truth)"
    except AnalysisError:
        pass
    return slope_from_attitude(imu), "attitude"


@dataclass(frozen=True)
class SeriesInfo:
    """What a run's DSE series (``stability_series``) was computed from."""

    slope_deg: float
    slope_source: str
    slope_factor: str
    dse_samples: int
    window_samples: int
    window_s: float


@dataclass(frozen=True)
class WindowSensitivity:
    """The DSE maximum with another derivative window."""

    window_s: float
    window_samples: int
    dse_max: float
    above_critical: bool


@dataclass(frozen=True)
class StabilitySummary:
    """What ``analyze stability`` reports of one run (``stability_summary``)."""

    run: str
    info: SeriesInfo
    samples: int
    duration_s: float
    dse_max: float
    dse_off_max: float
    dse_literal_max: float
    dse_max_logged: float | None
    dse_max_online: float | None
    dse_max_from: str | None
    differentiator: str
    dse_critical: float
    events: tuple[dict[str, Any], ...]  # limit, start_s, duration_s, peak, samples, shorter_than_window
    sensitivity: tuple[WindowSensitivity, ...]
    warnings: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        info = out.pop("info")
        return {"run": out.pop("run"), **info, **out}


def series_imu(path: str | Path, config: Config) -> tuple[pl.DataFrame, SeriesInfo]:
    """A run's /imu as its DSE needs it (the attitude dropped once the slope is had from it) and
    what its DSE is computed from (``valid`` not counted yet: 0)."""
    imu = topic_frame(path, "/imu", fields=IMU_FIELDS)
    n_win, span_s = imu_window(imu["log_time"].to_numpy(), config.analysis)
    if imu.height < n_win:
        raise AnalysisError(
            f"{path}: /imu has {imu.height} samples, fewer than the {n_win}-sample differentiator needs"
        )
    slope, source = run_slope_deg(path, imu)
    imu = imu.drop(cs.starts_with("orientation."))  # the DSE has no use for attitude: a long log's columns go
    return imu, SeriesInfo(float(slope), str(source), config.stability.slope_factor, 0, int(n_win), float(span_s))


def counted(path: str | Path, info: SeriesInfo, valid: int) -> SeriesInfo:
    """``info`` with its count of DSE samples, or an error where there is none."""
    if valid == 0:
        raise AnalysisError(
            f"{path}: no DSE sample can be computed: the /imu samples come in gap-free runs shorter than the "
            f"{info.window_samples}-sample differentiator (or hold no values)"
        )
    return replace(info, dse_samples=int(valid))


def stability_series(path: str | Path, config: Config) -> tuple[pl.DataFrame, SeriesInfo]:
    """The DSE of a run per IMU sample in both slope-factor modes, and what it was computed from."""
    imu, info = series_imu(path, config)
    frame = dse(imu, config, info.slope_deg)
    return frame, counted(path, info, int(frame["dse"].is_not_nan().sum()))


EVENT_COLUMNS = ("log_time", *DSE_CHANNELS, "slope_deg", "dse", *LIMIT_FLAGS)  # what ``events`` reads


def event_series(path: str | Path, config: Config) -> tuple[pl.DataFrame, dict[str, float], SeriesInfo]:
    """``stability_series`` as ``stability_summary`` needs it, a slice of rows at a time: the
    frame's ``EVENT_COLUMNS`` and the maxima of its ``dse``, ``dse_off`` and ``dse_literal``
    (every value the one ``stability_series`` gives; the per-sample modes of a long log are never
    all held at once)."""
    imu, info = series_imu(path, config)
    imu = with_derivatives(imu, config.analysis, jerk=False)  # once, over the whole run
    maxima = dict.fromkeys(("dse", "dse_off", "dse_literal"), math.nan)
    parts, valid = [], 0
    for start in range(0, imu.height, DSE_SLICE_ROWS):
        part = dse(imu.slice(start, DSE_SLICE_ROWS), config, info.slope_deg)
        for k in maxima:
            v = part[k].to_numpy()
            if not np.isnan(v).all():
                maxima[k] = float(np.fmax(maxima[k], np.nanmax(v)))  # fmax: a NaN so far gives way
        valid += int(part["dse"].is_not_nan().sum())
        parts.append(part.select(EVENT_COLUMNS))
    del imu
    return pl.concat(parts), maxima, counted(path, info, valid)


def events(frame: pl.DataFrame) -> pl.DataFrame:
    """One row per contiguous run of samples over a limit: flag, start, duration and peak."""
    rows = []
    t = frame["log_time"].to_numpy()
    t0 = int(t[0]) if t.size else 0
    peaks = {"exceeded": "dse"} | {f"over_{n}": n for n in DSE_CHANNELS} | {"over_beta": "slope_deg"}
    for flag in LIMIT_FLAGS:
        over = frame[flag].to_numpy()
        if not over.any():
            continue
        edges = np.diff(np.concatenate([[0], over.astype(np.int8), [0]]))
        starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
        vals = frame[peaks[flag]].to_numpy()
        for a, b in zip(starts.tolist(), ends.tolist(), strict=True):
            seg = vals[a:b]
            if not np.isfinite(seg).any():
                continue
            k = int(np.nanargmax(np.abs(seg)))
            dt = (int(t[b - 1]) - int(t[a])) / 1e9 if b - 1 > a else 0.0
            rows.append(
                {
                    "limit": flag,
                    "start_s": (int(t[a]) - t0) / 1e9,
                    "duration_s": dt,
                    "peak": float(seg[k]),
                    "samples": b - a,
                }
            )
    return pl.DataFrame(
        rows,
        schema={
            "limit": pl.String,
            "start_s": pl.Float64,
            "duration_s": pl.Float64,
            "peak": pl.Float64,
            "samples": pl.Int64,
        },
    )


SENSITIVITY = (0.5, 1.0, 2.0)  # the derivative window times these, for the verdict's sensitivity


def stability_summary(path: str | Path, config: Config) -> StabilitySummary:
    """What ``analyze stability`` reports of one run.

    Two DSEs exist and are labelled as such: ``dse_max`` is the **offline** DSE, computed here from
    the logged /imu with the analysis differentiator (a Savitzky-Golay slope over ``[analysis]
    derivative_window_s``, turned into samples at the log's rate, gaps respected);
    ``dse_max_logged`` is the maximum of the run's /stability topic (the simulator writes there
    the same 5-sample slope, centred on each IMU sample, so at 100 Hz it equals ``dse_max`` on evenly
    spaced samples; ``live`` writes its online estimate); ``dse_max_online`` (simulated runs) is
    the on-board estimate the simulator's loop judged while it drove: the same 5-sample slopes,
    each paired with the newest sample's specific force (a trailing window, no future samples).
    A simulated run's catalogue ``dse_max`` is the larger of those two, the value its outcome was
    judged on; ``dse_max_from`` says which. A longer window smooths more and lowers every peak
    (docs/results/table-vi-sim.md).

    An exceedance shorter than the differentiator's window is flagged (``shorter_than_window``):
    the window cannot resolve it. ``sensitivity`` gives the DSE maximum at half and twice the
    window, and a warning says so when the verdict (above or below critical) depends on it.
    """
    frame, maxima, info = event_series(path, config)
    ev = events(frame)
    t = frame["log_time"].to_numpy()
    samples, duration_s = frame.height, (int(t[-1]) - int(t[0])) / 1e9 if t.size else 0.0
    dse_max, dse_off_max, dse_literal_max = maxima["dse"], maxima["dse_off"], maxima["dse_literal"]
    del frame, t  # a long log's series is large: the window sensitivity below makes its own
    logged = None
    try:
        st = topic_frame(path, "/stability")
        if st.height and np.isfinite(st["dse"].to_numpy()).any():
            logged = float(np.nanmax(st["dse"].to_numpy()))
    except AnalysisError:
        pass
    online = _run_metric(path, "dse_max_online")
    crit = config.stability.dse_critical
    span = info.window_s
    rows = ev.to_dicts()
    for r in rows:
        r["shorter_than_window"] = bool(r["duration_s"] < span)
    imu = topic_frame(path, "/imu", fields=IMU_FIELDS).drop(cs.starts_with("orientation."))
    sens = []
    for k in SENSITIVITY:
        a = replace(config.analysis, derivative_window_s=config.analysis.derivative_window_s * k)
        c = replace(config, analysis=a)
        v = dse_max if k == 1.0 else float(np.nanmax(dse_values(imu, c, info.slope_deg)))
        n, w = imu_window(imu["log_time"].to_numpy(), a)
        sens.append(WindowSensitivity(w, n, v, bool(v > crit)))
    warnings = list(run_warnings(path))
    if len({x.above_critical for x in sens}) > 1:
        warnings.append(
            "the verdict depends on the derivative window: DSE max "
            + ", ".join(f"{x.dse_max:.2f} at {x.window_s * 1e3:.0f} ms" for x in sens)
            + f" against the critical {crit:.2f}"
        )
    crossings = [r for r in rows if r["limit"] == "exceeded"]
    if crossings and all(r["shorter_than_window"] for r in crossings):
        warnings.append(
            f"every crossing of the critical DSE ({len(crossings)}) is shorter than the differentiator's window "
            f"({span * 1e3:.0f} ms): impulses the window cannot resolve, not a sustained instability"
        )
    return StabilitySummary(
        run=str(path),
        info=info,
        samples=samples,
        duration_s=duration_s,
        dse_max=dse_max,
        dse_off_max=dse_off_max,
        dse_literal_max=dse_literal_max,
        dse_max_logged=logged,
        dse_max_online=online,
        dse_max_from=None
        if logged is None or online is None
        else ("the on-board (trailing) estimate" if online > logged else "the logged /stability"),
        differentiator=f"Savitzky-Golay over {info.window_samples} samples ({span * 1e3:.0f} ms)",
        dse_critical=crit,
        events=tuple(rows),
        sensitivity=tuple(sens),
        warnings=tuple(warnings),
    )


def _run_metric(path: str | Path, key: str) -> float | None:
    """One of a simulated run's metrics (its ``run`` metadata), None where the run has none."""
    try:
        with LogReader(run_file(path)) as r:
            raw = r.metadata().get("run", {}).get("metrics")
    except WorkbenchError:
        return None
    try:
        value = json.loads(raw).get(key) if raw else None
    except (json.JSONDecodeError, AttributeError):
        return None
    return float(value) if isinstance(value, int | float) else None


def run_integrity(path: str | Path) -> bytes:
    """The integrity report an ingest attached to a field run (b"" for a run without one)."""
    try:
        with LogReader(run_file(path)) as r:
            return r.attachments().get(ATTACHMENT_INTEGRITY, b"")
    except WorkbenchError:
        return b""


def run_warnings(path: str | Path) -> list[str]:
    """What the ingest of a field run warned of (its integrity report: mounting, conventions,
    clocks, spans); empty for a run without one."""
    return integrity_warnings(run_integrity(path))
