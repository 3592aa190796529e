"""A run's steps on a control grid, and the episodes they form, as a data set spec says.

``run_steps``: the paper's 12 inputs (and the echo-memory extras) and the expert's drive-wheel
speeds on the run's /imu clock at ``rate`` Hz (the definition the learned controller uses at run
time, ``workbench.core.features``). ``spec_steps``: any spec's observations and actions on a grid
(the paper's grid where the spec reads the paper's inputs, else the span of its streams), each
stream aligned by its own rule and counted where it is missing. ``episodes``: the steps cut into
episodes (one per run, or at stops or gaps).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import polars as pl

from analysis.dataspec import ALIGNS, DatasetSpec, Stream
from analysis.derived import attitude, with_derivatives
from analysis.frames import AnalysisError, align, topic_frames
from analysis.stability import dse
from workbench.core.config import Config, ExpertConfig
from workbench.core.features import (
    EXTRAS,
    FEATURES,
    YAW,
    echo_memory,
    feature_matrix,
    onboard_slope,
    signed_slope_rad,
)
from workbench.core.logfile import LogReader

# The trigger distance L_T that the echo-memory extras use: the paper's (recorded in info.json).
TRIGGER_DISTANCE_M = ExpertConfig().trigger_distance_m
NEEDED = ("/imu", "/tracks/cmd", "/sonar/a", "/sonar/b", "/sonar/c", "/sonar/d", "/sonar/e")


def run_steps(
    path: Path,
    rate_hz: float,
    extras: tuple[str, ...] = (),
    trigger_distance_m: float = TRIGGER_DISTANCE_M,
    reader: LogReader | None = None,
    digest: str | None = None,
    frames: dict[str, pl.DataFrame] | None = None,
) -> pl.DataFrame:
    """The features (the paper's 12, then ``extras``) and targets of one run on its control grid.
    ``reader``, ``digest``: the run already open and its sha256 (else the run is opened here);
    ``frames``: its topics already read (``NEEDED`` among them)."""
    if reader is None:
        with LogReader(path) as opened:
            return run_steps(path, rate_hz, extras, trigger_distance_m, opened, digest, frames)
    topics = set(reader.topics())
    for t in NEEDED:
        if t not in topics:
            raise AnalysisError(f"{path}: the run has no {t} topic, which a data set needs")
    if frames is None:
        frames = topic_frames(path, list(NEEDED), reader=reader, digest=digest)
    imu = attitude(frames["/imu"])
    t0, t1 = int(imu["log_time"][0]), int(imu["log_time"][-1])
    step = round(1e9 / rate_hz)
    grid = pl.DataFrame({"log_time": np.arange(t0, t1 + 1, step, dtype=np.int64)})
    g = align(
        grid,
        imu.select(
            "log_time",
            "roll",
            "pitch",
            "yaw",
            pl.col("linear_acceleration.x").alias("ax"),
            pl.col("linear_acceleration.y").alias("ay"),
            pl.col("linear_acceleration.z").alias("az"),
        ),
        "hold",
    )
    caps = []
    for grp in "abcde":
        son = frames[f"/sonar/{grp}"]
        caps.append(float(son["max_range"][0]) if son.height else 5.0)
        g = align(g, son.select("log_time", pl.col("range").cast(pl.Float64).alias(f"r_{grp}")), "hold")
    cmd = frames["/tracks/cmd"]
    vel = np.asarray(np.stack(cmd["velocity"].to_list()), dtype=np.float64).reshape(cmd.height, -1)
    g = align(g, pl.DataFrame({"log_time": cmd["log_time"], "omega_l": vel[:, 0], "omega_r": vel[:, 1]}), "hold")
    g = g.drop_nulls()
    yaw0 = float(imu["yaw"][0])
    along, cross = onboard_slope(g["roll"].to_numpy(), g["pitch"].to_numpy())
    x = feature_matrix(
        g.select(f"r_{grp}" for grp in "abcde").to_numpy(),
        tuple(caps),
        signed_slope_rad(along, cross),
        g["roll"].to_numpy(),
        g["pitch"].to_numpy(),
        g["yaw"].to_numpy() - yaw0,
        g.select("ax", "ay", "az").to_numpy(),
    )
    out = pl.DataFrame({"step": np.arange(g.height, dtype=np.int64), "log_time": g["log_time"]})
    out = out.with_columns([pl.Series(name, x[:, k]) for k, name in enumerate(FEATURES)])
    out = out.with_columns(pl.Series("slope_along_rad", along), pl.Series("slope_cross_rad", cross))
    if extras:
        r = g.select(f"r_{grp}" for grp in "abcde").to_numpy()
        mem = echo_memory(g["log_time"].to_numpy(), r, x[:, YAW], trigger_distance_m)
        out = out.with_columns([pl.Series(name, mem[:, EXTRAS.index(name)]) for name in extras])
    return out.with_columns(g["omega_l"], g["omega_r"])


def _field(frame: pl.DataFrame, s: Stream, path: Path) -> pl.Series:
    if s.field not in frame.columns:
        near = [c for c in frame.columns if c != "log_time" and not c.startswith("header.")]
        raise AnalysisError(
            f"{path}: {s.topic} has no field {s.field!r} (stream {s.name}); its fields: {', '.join(near[:20])}"
        )
    col = frame[s.field]
    if s.index is None:
        if not col.dtype.is_numeric():
            raise AnalysisError(
                f"{path}: {s.topic} {s.field} is {col.dtype}, not a number; give an element: {s.field}[0]"
            )
        return col.cast(pl.Float64)
    if isinstance(col.dtype, pl.Array):
        width = col.dtype.size
    elif isinstance(col.dtype, pl.List):
        width = int(col.list.len().min() or 0)  # type: ignore[arg-type]
    else:
        raise AnalysisError(f"{path}: {s.topic} {s.field} is a {col.dtype}, not an array; drop the [{s.index}]")
    if s.index >= width:
        raise AnalysisError(f"{path}: {s.topic} {s.field}[{s.index}] is past the field's {width} elements")
    got = col.arr.get(s.index) if isinstance(col.dtype, pl.Array) else col.list.get(s.index, null_on_oob=True)
    return got.cast(pl.Float64)


def scan_sectors(frame: pl.DataFrame, n: int) -> np.ndarray:
    """The nearest return per sector of each LaserScan (``(messages, n)``): the scan's angular span
    cut into ``n`` equal sectors; a sector with no return within [range_min, range_max] reads
    range_max (as a sonar group with no echo reads its maximum range)."""
    out = np.empty((frame.height, n))
    for i, row in enumerate(frame.select("angle_min", "angle_increment", "range_min", "range_max", "ranges").rows()):
        a0, inc, lo, hi, ranges = row
        r = np.asarray(ranges, dtype=np.float64)
        ang = a0 + inc * np.arange(r.size)
        span = (ang[-1] - ang[0]) if r.size > 1 else 1.0
        k = np.clip(((ang - ang[0]) / (span or 1.0) * n).astype(int), 0, n - 1) if r.size else np.zeros(0, int)
        ok = np.isfinite(r) & (r >= lo) & (r <= hi)
        best = np.full(n, float(hi))
        np.minimum.at(best, k[ok], r[ok])
        out[i] = best
    return out


# the fields of its topic a derived stream reads (by the start of its name)
STREAM_FIELDS = {
    "attitude.": ("orientation",),
    "alpha.": ("angular_velocity", "linear_acceleration"),
    "dse": ("angular_velocity", "linear_acceleration"),
}


def _fields(streams: list[Stream], topics: set[str]) -> dict[str, list[str]]:
    """Of each of ``topics``, the fields ``streams`` read (a topic with a stream that needs more:
    a scan's sectors, or the paper's features, which the caller leaves out of ``topics``, is read
    whole)."""
    out: dict[str, dict[str, None]] = {}
    whole: set[str] = set()
    for s in streams:
        names = (
            (s.field,)
            if not s.derived
            else next((v for k, v in STREAM_FIELDS.items() if s.derived.startswith(k)), None)
        )
        if names is None:
            whole.add(s.topic)
        else:
            out.setdefault(s.topic, {}).update(dict.fromkeys(names))
    return {t: list(f) for t, f in out.items() if t in topics and t not in whole}


def _values(frames: dict[str, pl.DataFrame], s: Stream, path: Path, config: Config) -> pl.DataFrame:
    """The stream's samples (``log_time`` and its columns) before alignment. A topic's attitude
    and derivatives are computed once and kept in ``frames`` (keys ``(topic, kind)``), whichever
    streams of the spec use them."""
    frame = frames[s.topic]
    t = frame.select("log_time")
    if not s.derived:
        return t.with_columns(_field(frame, s, path).alias(s.name))
    kind = s.derived
    if kind.startswith("attitude."):
        if "orientation.w" not in frame.columns:
            raise AnalysisError(f"{path}: {s.topic} has no orientation, which {kind} (stream {s.name}) needs")
        key = f"{s.topic} attitude"  # no topic name holds a space
        if key not in frames:
            frames[key] = attitude(frame)
        return t.with_columns(frames[key][kind.split(".")[1]].alias(s.name))
    if kind.startswith(("alpha.", "dse")):
        key = f"{s.topic} derivatives"
        if key not in frames:
            frames[key] = with_derivatives(frame, config.analysis)
        if kind == "dse":
            return t.with_columns(dse(frames[key], config)["dse_off"].alias(s.name))
        return t.with_columns(frames[key][f"alpha_{kind[-1]}"].alias(s.name))
    if kind == "scan.sectors":
        if "ranges" not in frame.columns:
            raise AnalysisError(f"{path}: {s.topic} is not a LaserScan (no ranges), which scan.sectors needs")
        v = scan_sectors(frame, s.sectors)
        return t.with_columns([pl.Series(c, v[:, k]) for k, c in enumerate(s.columns)])
    raise AnalysisError(f"{path}: derived {kind!r} (stream {s.name}) is not computed here")


@dataclass
class RunSteps:
    """A run's steps under a spec: ``frame`` (step, log_time, the spec's columns, ``valid``), per
    stream how many grid steps had no usable sample, and how many of its source samples lay
    outside its valid range (never used)."""

    frame: pl.DataFrame
    missing: dict[str, int] = field(default_factory=dict)
    outside_valid: dict[str, int] = field(default_factory=dict)
    events_ns: np.ndarray | None = None  # the event topic's message times (split_at = "events")


def spec_steps(path: Path, spec: DatasetSpec, reader: LogReader, digest: str, config: Config | None = None) -> RunSteps:
    """The spec's observations and actions of one run on its grid, each stream missing where its
    sample is older than its ``max_age_s`` or outside its ``valid`` range."""
    cfg = config or Config()
    streams = (*spec.observations, *spec.actions)
    own = [s for s in streams if not s.derived.startswith("paper.")]
    have = set(reader.topics())
    for s in own:
        if s.topic not in have:
            raise AnalysisError(f"{path}: the run has no {s.topic} topic (stream {s.name})")
    event = spec.episodes.event_topic
    if event and event not in have:
        raise AnalysisError(f"{path}: the run has no {event} topic, whose messages the spec's episodes start at")
    wanted = {s.topic for s in own} | (set(NEEDED) & have if spec.paper else set()) | ({event} if event else set())
    # one pass over the file, reading of each topic only the fields the streams use
    frames = topic_frames(
        path,
        sorted(wanted),
        reader=reader,
        digest=digest,
        fields=_fields(own, wanted - set(NEEDED) if spec.paper else wanted),
    )
    step = round(1e9 / spec.rate_hz)
    paper = None
    if spec.paper:
        extras = tuple(e for e in EXTRAS if f"paper.{e}" in {s.derived for s in streams})
        paper = run_steps(path, spec.rate_hz, extras, reader=reader, digest=digest, frames=frames)
        grid = paper.select("step", "log_time")
    else:
        used = [frames[s.topic]["log_time"] for s in own if frames[s.topic].height]
        if not used:
            raise AnalysisError(f"{path}: none of the spec's topics has a sample")
        t0, t1 = min(int(u.min()) for u in used), max(int(u.max()) for u in used)  # type: ignore[arg-type]
        times = np.arange(t0, t1 + 1, step, dtype=np.int64)
        grid = pl.DataFrame({"step": np.arange(times.size, dtype=np.int64), "log_time": times})
    out = grid
    missing: dict[str, int] = {}
    outside: dict[str, int] = {}
    ok = np.ones(grid.height, dtype=bool)
    for s in streams:
        if s.derived.startswith("paper."):
            assert paper is not None
            out = out.with_columns(paper[s.derived.removeprefix("paper.")].alias(s.name))
        else:
            vals = _values(frames, s, path, cfg)
            if s.valid is not None:  # a sample outside the valid range is no sample: the grid never uses it
                inside = pl.all_horizontal(pl.col(c).is_between(*s.valid) for c in s.columns)
                outside[s.name] = vals.height - int(vals.select(inside.sum()).item())
                vals = vals.filter(inside)
            tol = None if s.max_age_s is None else round(s.max_age_s * 1e9)
            out = align(out, vals, ALIGNS[s.align], tol)
        for c in s.columns:
            bad = ~np.isfinite(out[c].to_numpy().astype(np.float64))  # nulls become NaN
            ok &= ~bad
            missing[s.name] = missing.get(s.name, 0) + int(bad.sum())
    out = out.with_columns(pl.Series("valid", ok)).select("step", "log_time", *spec.features, *spec.targets, "valid")
    events = frames[event]["log_time"].to_numpy() if event else None
    return RunSteps(out.with_columns(pl.col(pl.Float64).fill_null(np.nan)), missing, outside, events)


@dataclass(frozen=True)
class Episode:
    """Steps ``[start, end)`` of a run's frame that form one episode."""

    index: int
    start: int
    end: int


def _runs_of(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True in ``mask``."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist(), strict=True))


def episodes(frame: pl.DataFrame, spec: DatasetSpec, events_ns: np.ndarray | None = None) -> tuple[list[Episode], int]:
    """The run's episodes under the spec, and how many steps lie in the stops or gaps between
    them (left out). Episodes shorter than ``min_s`` are left out too (their steps counted);
    ``events_ns``: the times at which episodes start (``split_at = "events"``; steps before the
    first event are left out)."""
    n = frame.height
    rule = spec.episodes
    cut = np.zeros(n, dtype=bool)  # steps that separate episodes
    per = 1.0 / spec.rate_hz
    starts = {0}
    if rule.split_at == "events":
        t = frame["log_time"].to_numpy()
        ev = np.sort(np.asarray(events_ns if events_ns is not None else [], dtype=np.int64))
        first = int(np.searchsorted(t, ev[0])) if ev.size else n
        cut[:first] = True
        starts = {int(k) for k in np.searchsorted(t, ev) if k < n}
    elif rule.split_at == "stops":
        act = frame.select(spec.targets).to_numpy().astype(np.float64)
        still = np.all(np.isfinite(act) & (np.abs(act) <= rule.stop_tolerance), axis=1)
        for a, b in _runs_of(still):
            if (b - a) * per >= rule.stop_s:
                cut[a:b] = True
    elif rule.split_at == "gaps":
        for a, b in _runs_of(~frame["valid"].to_numpy()):
            if (b - a) * per >= rule.gap_s:
                cut[a:b] = True
    out: list[Episode] = []
    left = int(cut.sum())
    piece = round(rule.max_s * spec.rate_hz) if rule.max_s else 0
    bounds = sorted(starts)
    spans = []
    for a, b in _runs_of(~cut):  # an event inside a span starts a new episode there
        inner = [k for k in bounds if a < k < b]
        edges = [a, *inner, b]
        spans += list(itertools.pairwise(edges))
    for a0, b0 in spans:
        for a in range(a0, b0, piece or b0 - a0):
            b = min(b0, a + piece) if piece else b0
            if (b - a) * per < rule.min_s:
                left += b - a
                continue
            out.append(Episode(len(out), a, b))
    return out, left
