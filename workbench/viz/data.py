"""What a recording shows, computed by the analysis stage: one run's frames and derived series."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from analysis.derived import attitude, imu_window, with_derivatives
from analysis.frames import AnalysisError, topic_frames
from analysis.stability import IMU_FIELDS, dse_values, run_slope_deg
from workbench.core import catalog
from workbench.core.config import Config
from workbench.core.contract import SONAR_TOPICS
from workbench.core.errors import WorkbenchError
from workbench.core.files import sha256_of
from workbench.core.frames import enu_of, valid_fixes
from workbench.core.logfile import LogReader, in_fields


class ViewError(WorkbenchError):
    """A run that cannot be shown; one line, no traceback."""


@dataclass
class RunData:
    path: Path
    run_id: str
    meta: dict[str, str]
    scenario: dict[str, Any] | None  # the simulator's scenario.json (terrain, obstacles), if any
    imu: pl.DataFrame | None  # with roll/pitch/yaw and alpha_* columns
    dse: pl.DataFrame | None
    odom: pl.DataFrame | None  # log_time, x, y, z, qx, qy, qz, qw
    sonar: dict[str, pl.DataFrame] = field(default_factory=dict)  # group -> log_time, range, max_range
    tracks_cmd: pl.DataFrame | None = None  # log_time, left, right
    tracks_state: pl.DataFrame | None = None
    decision: pl.DataFrame | None = None  # log_time, condition, phase
    sources: dict[str, pl.DataFrame] = field(default_factory=dict)  # a run without contract topics: topic -> numbers
    notes: list[str] = field(default_factory=list)  # what cannot be shown, and why

    @property
    def t0(self) -> int:
        starts = [int(f["log_time"][0]) for f in self.frames() if f.height]
        return min(starts) if starts else 0

    @property
    def t1(self) -> int:
        ends = [int(f["log_time"][-1]) for f in self.frames() if f.height]
        return max(ends) if ends else 0

    def frames(self) -> list[pl.DataFrame]:
        out = [
            self.imu,
            self.odom,
            self.tracks_cmd,
            self.tracks_state,
            self.decision,
            *self.sonar.values(),
            *self.sources.values(),
        ]
        return [f for f in out if f is not None]


ODOM_POSE = ("pose.pose.position", "pose.pose.orientation")
TF_POSE = ("transforms.0.transform.translation", "transforms.0.transform.rotation")
VIEW_FIELDS = {"/imu": IMU_FIELDS, "/odom": ODOM_POSE, "/tf": TF_POSE}  # what the viewer reads of these


def _speeds(frame: pl.DataFrame) -> pl.DataFrame:
    vel = frame["velocity"].to_list()
    left = [float(v[0]) if v is not None and len(v) > 0 else math.nan for v in vel]
    right = [float(v[1]) if v is not None and len(v) > 1 else math.nan for v in vel]
    return pl.DataFrame({"log_time": frame["log_time"], "left": left, "right": right})


def _pose(frame: pl.DataFrame, position: str, orientation: str) -> pl.DataFrame:
    """log_time, x, y, z, qx, qy, qz, qw from an /odom or /tf frame."""
    return frame.select(
        "log_time",
        *[pl.col(f"{position}.{a}").alias(a) for a in "xyz"],
        *[pl.col(f"{orientation}.{a}").alias(f"q{a}") for a in "xyzw"],
    )


def _gps_pose(gps: pl.DataFrame, imu: pl.DataFrame | None) -> pl.DataFrame | None:
    """log_time, x, y, z, qx, qy, qz, qw from /gps fixes (east, north, up from the first valid fix),
    the orientation the IMU's at each fix (identity without an IMU)."""
    lat, lon = gps["latitude"].to_numpy(), gps["longitude"].to_numpy()
    alt = gps["altitude"].to_numpy() if "altitude" in gps.columns else np.zeros(lat.size)
    ok = valid_fixes(lat, lon)
    if ok.sum() < 2:
        return None
    t = gps["log_time"].to_numpy()[ok]
    east, north = enu_of(lat[ok], lon[ok])
    up = np.nan_to_num(alt[ok] - alt[ok][0])
    q = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    if imu is not None and imu.height and all(f"orientation.{a}" in imu.columns for a in "xyzw"):
        ti = imu["log_time"].to_numpy()
        k = np.clip(np.searchsorted(ti, t), 0, ti.size - 1)
        q = np.column_stack([imu[f"orientation.{a}"].to_numpy()[k] for a in "xyzw"])
    return pl.DataFrame(
        {"log_time": t, "x": east, "y": north, "z": up, "qx": q[:, 0], "qy": q[:, 1], "qz": q[:, 2], "qw": q[:, 3]}
    )


def _trajectory(d: RunData, topics: set[str], frames: dict[str, Any]) -> None:
    """The vehicle's pose for the 3D view: /odom, else /tf, else the GNSS track (a note says which)."""
    if "/odom" in topics:
        d.odom = _pose(frames["/odom"], *ODOM_POSE)
    elif "/tf" in topics:
        d.odom = _pose(frames["/tf"], *TF_POSE)
    elif "/gps" in topics and (gps := _gps_pose(frames["/gps"], d.imu)) is not None:
        d.odom = gps
        d.notes.append(
            "no /odom or /tf: the trajectory is the GNSS track on a local ENU plane at the first fix"
            + (" (attitude from /imu)" if d.imu is not None else " (no attitude: the vehicle is drawn level)")
        )
    else:
        d.notes.append("no /odom, /tf or /gps: the 3D view has no vehicle pose or trajectory (the plots are complete)")


def load(path: str | Path, config: Config) -> RunData:
    """Read a run for playback (a run on a URI: its checked copy, ``catalog.local_copy``); an
    unreadable file is a ``ViewError``, a missing topic a note."""
    p = catalog.local_copy(path)[0]
    if p.is_dir():
        hint = f"--campaign {p}" if (p / "runs").is_dir() else "one of its .mcap files, or --campaign CAMPAIGN"
        raise ViewError(f"{p}: is a folder; give {hint}")
    if not p.is_file():
        raise ViewError(f"{p}: no such run file")
    try:
        with LogReader(p) as r:
            topics = set(r.topics())
            meta = r.metadata().get("run", {})
            att = r.attachments()
    except WorkbenchError as err:
        raise ViewError(f"{p}: unreadable MCAP ({err}); try 'workbench doctor {p}' and 'workbench recover'") from None
    except Exception as err:
        raise ViewError(f"{p}: unreadable MCAP ({type(err).__name__}: {err}); try 'workbench doctor {p}'") from None
    scenario = None
    if "scenario.json" in att:
        try:
            scenario = json.loads(att["scenario.json"])
        except ValueError:
            scenario = None
    d = RunData(p, str(meta.get("run_id", p.stem)), dict(meta), scenario, None, None, None)
    # One pass over the file for every topic shown (and into the analysis cache, which the DSE reads).
    wanted = [
        t
        for t in (
            "/imu",
            "/odom",
            "/stability",
            "/gps",
            *SONAR_TOPICS,
            "/tracks/cmd",
            "/tracks/state",
            "/expert/decision",
        )
        if t in topics
    ]
    if "/odom" not in topics and "/tf" in topics:
        wanted.append("/tf")
    frames = topic_frames(p, wanted, fields=VIEW_FIELDS)
    if "/imu" in topics:
        d.imu = attitude(frames.pop("/imu"))
    _trajectory(d, topics, frames)  # a GNSS track takes its attitude from the orientation
    if d.imu is not None:
        # Kept of a long log's /imu: what the plots and the DSE use (the orientation is in roll,
        # pitch and yaw now), so that its columns are held once.
        d.imu = d.imu.drop(*(c for c in d.imu.columns if in_fields(c, ("orientation",))))
        if d.imu.height >= imu_window(d.imu["log_time"].to_numpy(), config.analysis)[0]:
            d.imu = with_derivatives(d.imu, config.analysis, jerk=False)
            slope, _ = run_slope_deg(p, d.imu)
            d.dse = pl.DataFrame({"log_time": d.imu["log_time"], "dse": dse_values(d.imu, config, slope)})
        else:
            d.notes.append(f"/imu has {d.imu.height} samples: too few for angular accelerations and the DSE")
    else:
        d.notes.append("no /imu: no attitude, acceleration or DSE plots")
    for t in SONAR_TOPICS:
        if t in topics:
            d.sonar[t[-1]] = frames[t].select("log_time", "range", "max_range")
    if not d.sonar:
        d.notes.append("no /sonar/*: no sonar rays")
    if "/tracks/cmd" in topics:
        d.tracks_cmd = _speeds(frames["/tracks/cmd"])
    if "/tracks/state" in topics:
        d.tracks_state = _speeds(frames["/tracks/state"])
    if "/expert/decision" in topics:
        d.decision = frames["/expert/decision"].select("log_time", "condition", "phase")
    if scenario is None and d.odom is not None:
        d.notes.append("no scenario.json (not a simulated run): terrain and obstacles are unknown, not drawn")
    if not d.frames():  # a run of source streams only (a LeRobot data set's episode, a log no mapping reads)
        d.sources, skipped = source_series(p, sorted(topics))
        if not d.sources:
            raise ViewError(
                f"{p}: none of the contract topics is in the file, and no source stream with numbers to plot; "
                "ingest it first ('workbench ingest')"
            )
        d.notes.append(
            f"no contract topics: the numeric fields of {len(d.sources)} source stream(s) are plotted as they are"
            + (f" ({len(skipped)} not: {', '.join(skipped[:3])})" if skipped else "")
        )
    return d


MAX_SOURCE_TOPICS = 32
MAX_SOURCE_FIELDS = 24  # per topic (an array field counts each element)


def source_series(path: Path, topics: list[str]) -> tuple[dict[str, pl.DataFrame], list[str]]:
    """Each source stream's numeric fields (an array field's elements as ``name[k]``) as
    ``log_time`` and float columns, at most ``MAX_SOURCE_TOPICS`` topics of ``MAX_SOURCE_FIELDS``;
    and the topics that hold none or cannot be decoded."""
    out: dict[str, pl.DataFrame] = {}
    skipped: list[str] = []
    digest = sha256_of(path)  # one hash and one open for every topic
    with LogReader(path) as reader:
        frames = {}
        for t in topics[:MAX_SOURCE_TOPICS]:
            try:
                frames[t] = topic_frames(path, [t], reader=reader, digest=digest)[t]
            except (AnalysisError, WorkbenchError):
                skipped.append(t)
    for t, frame in frames.items():
        cols: list[pl.Series] = []
        for name, dtype in frame.schema.items():
            if name == "log_time" or name.startswith("header.") or len(cols) >= MAX_SOURCE_FIELDS:
                continue
            if dtype.is_numeric():
                cols.append(frame[name].cast(pl.Float64))
            elif isinstance(dtype, pl.Array) and dtype.inner.is_numeric():
                width = min(dtype.size, MAX_SOURCE_FIELDS - len(cols))
                cols += [frame[name].arr.get(k).cast(pl.Float64).alias(f"{name}[{k}]") for k in range(width)]
        if cols and frame.height:
            out[t] = pl.DataFrame([frame["log_time"], *cols])
        else:
            skipped.append(t)
    return out, skipped + topics[MAX_SOURCE_TOPICS:]


def safe_name(text: str) -> str:
    """An entity-path component."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in text) or "run"


def dse_max(d: RunData) -> float:
    if d.dse is None or not d.dse.height:
        raise AnalysisError(f"{d.path}: no DSE")
    return float(np.nanmax(d.dse["dse"].to_numpy()))
