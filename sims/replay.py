"""Replay: the virtual prototype driven by a log's own recorded commands (the run's twin).

The commands come from /tracks/cmd (drive-wheel speeds, rad/s) or, failing that, /cmd_vel
(centre speed and yaw rate, turned into wheel speeds as the vehicle's controller does, through
``[drive] command_separation_m``). The twin starts at the first command, from the log's state
there (pose and heading from /odom or the IMU's orientation, speed from /odom or the wheel
speeds), holds each command until the next one (the simulator's control step runs at its full
100 Hz for a replay), runs until the log's last sample, and is written on the log's own clock:
its times are the log's, its pose starts where the log's does. The run metadata names the run
it replays (``replay_of``, ``twin``), the vehicle and the drive parameters used.

The kinematic backend replays any vehicle; the physics backend models tracked vehicles on soil
and refuses a differential-drive one.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ingest.simrun import SimRecord, write_sim_run
from sims.geometry import SLOPE_KINDS
from sims.record import PHYSICS_HZ, SIM_EPOCH_NS
from sims.scenario import GROUNDS, MAX_SLOPE_DEG, Scenario
from workbench.core.config import Config, config_from_dict
from workbench.core.controller import Observation, TrackCommand
from workbench.core.drive import Drive, twist_to_wheels
from workbench.core.errors import ScenarioError, WorkbenchError
from workbench.core.logfile import LogReader

BACKENDS = ("kinematic", "physics")


class TwinError(WorkbenchError):
    """A log cannot be replayed (no commands, no time span)."""


@dataclass
class LogDrive:
    """What a replay needs from a log: its commands as wheel speeds and its starting state."""

    path: Path
    run_id: str
    source: str  # the topic the commands came from
    t_ns: np.ndarray  # command times, log clock
    wheels: np.ndarray  # (n, 2) commanded wheel speeds, rad/s
    start_ns: int
    end_ns: int
    pose0: tuple[float, float, float]  # x, y (m), heading (rad) at the start
    speed0: float  # m/s at the start
    meta: dict[str, str] = field(default_factory=dict)

    def command_at(self, t_ns: np.ndarray) -> np.ndarray:
        """The command in force at each time (held from the last one at or before it; before
        the first command, the first command)."""
        k = np.searchsorted(self.t_ns, t_ns, side="right") - 1
        return self.wheels[np.clip(k, 0, self.t_ns.size - 1)]


def _vec(cols: dict[str, np.ndarray], key: str, n: int) -> np.ndarray | None:
    v = cols.get(key)
    if v is None:
        return None
    a = np.asarray(v)
    if a.dtype == object:
        try:
            a = np.stack([np.asarray(x, dtype=np.float64) for x in a])
        except ValueError:
            return None
    return a.reshape(n, -1).astype(np.float64)


def yaw_of(qx: np.ndarray, qy: np.ndarray, qz: np.ndarray, qw: np.ndarray) -> np.ndarray:
    return np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))


def read_drive(path: str | Path, cfg: Config) -> LogDrive:
    """The commands and the starting state of the run at ``path``."""
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"{p}: no such run file")
    with LogReader(p) as r:
        topics = r.topics()
        meta = r.metadata().get("run", {})
        if "/tracks/cmd" in topics and topics["/tracks/cmd"].count:
            c = r.read_columns("/tracks/cmd")
            t = np.asarray(c["log_time"], dtype=np.int64)
            vel = _vec(c, "velocity", t.size)
            if vel is None or vel.shape[1] < 2:
                raise TwinError(f"{p}: /tracks/cmd has no left and right velocities to replay")
            wheels, source = vel[:, :2], "/tracks/cmd (drive-wheel speeds)"
        elif "/cmd_vel" in topics and topics["/cmd_vel"].count:
            c = r.read_columns("/cmd_vel")
            t = np.asarray(c["log_time"], dtype=np.int64)
            wheels = twist_to_wheels(
                np.asarray(c["twist.linear.x"], dtype=np.float64),
                np.asarray(c["twist.angular.z"], dtype=np.float64),
                cfg.drive_wheel_radius_m,
                cfg.command_separation_m,
            )
            source = (
                f"/cmd_vel (through radius {cfg.drive_wheel_radius_m:g} m, separation {cfg.command_separation_m:g} m)"
            )
        else:
            raise TwinError(f"{p}: no recorded commands (/tracks/cmd or /cmd_vel) to replay")
        odom = r.read_columns("/odom") if "/odom" in topics and topics["/odom"].count else None
        imu = r.read_columns("/imu") if "/imu" in topics and topics["/imu"].count else None
        state = r.read_columns("/tracks/state") if "/tracks/state" in topics and topics["/tracks/state"].count else None
    ends = [int(np.max(c["log_time"])) for c in (odom, imu, state) if c is not None]
    ok = np.isfinite(wheels).all(axis=1)
    t, wheels = t[ok], wheels[ok]
    if t.size == 0:
        raise TwinError(f"{p}: the recorded commands hold no finite values")
    order = np.argsort(t, kind="stable")
    t, wheels = t[order], wheels[order]
    start = int(t[0])
    end = max(ends) if ends else int(t[-1])
    if end - start < 1_000_000_000:
        raise TwinError(f"{p}: less than 1 s between the first command and the end of the log")
    x0 = y0 = yaw0 = 0.0
    speed0 = 0.0
    if odom is not None:
        to = np.asarray(odom["log_time"], dtype=np.int64)
        k = int(np.clip(np.searchsorted(to, start), 0, to.size - 1))
        x0, y0 = float(odom["pose.pose.position.x"][k]), float(odom["pose.pose.position.y"][k])
        q = [float(odom[f"pose.pose.orientation.{a}"][k]) for a in "xyzw"]
        yaw0 = float(yaw_of(*(np.array([v]) for v in q))[0])
        speed0 = float(odom["twist.twist.linear.x"][k])
    elif imu is not None:
        ti = np.asarray(imu["log_time"], dtype=np.int64)
        k = int(np.clip(np.searchsorted(ti, start), 0, ti.size - 1))
        q = [float(imu[f"orientation.{a}"][k]) for a in "xyzw"]
        if all(math.isfinite(v) for v in q) and any(q):
            yaw0 = float(yaw_of(*(np.array([v]) for v in q))[0])
    if odom is None and state is not None:
        ts = np.asarray(state["log_time"], dtype=np.int64)
        vel = _vec(state, "velocity", ts.size)
        if vel is not None and vel.shape[1] >= 2:
            k = int(np.clip(np.searchsorted(ts, start), 0, ts.size - 1))
            speed0 = 0.5 * float(vel[k, 0] + vel[k, 1]) * cfg.drive_wheel_radius_m
    if not math.isfinite(speed0):
        speed0 = 0.0
    return LogDrive(p, meta.get("run_id", p.stem), source, t, wheels, start, end, (x0, y0, yaw0), speed0, meta)


class ReplayController:
    """A ``Controller`` that gives the log's command in force at each step."""

    def __init__(self, log: LogDrive) -> None:
        self.log = log
        self.shift = SIM_EPOCH_NS - log.start_ns  # simulator time = log time + shift

    def reset(self, initial_heading: float) -> None:
        pass

    def step(self, obs: Observation) -> TrackCommand:
        w = self.log.command_at(np.array([obs.t_ns - self.shift]))[0]
        return TrackCommand(float(w[0]), float(w[1]), None)


def ground_of(meta: dict[str, str]) -> tuple[str, float, str, int]:
    """The slope and ground a run was driven on, from its metadata (flat ground where it says
    nothing usable): slope kind, angle (deg), ground, seed."""
    kind = meta.get("slope_kind", "") or "flat"
    try:
        slope = abs(float(meta.get("slope_deg") or 0.0))
        seed = int(meta.get("seed") or 0)
    except ValueError:
        return "flat", 0.0, "plane", 0
    if kind not in SLOPE_KINDS or not math.isfinite(slope) or slope > MAX_SLOPE_DEG:
        return "flat", 0.0, "plane", 0
    ground = meta.get("ground", "") if meta.get("ground", "") in GROUNDS else "plane"
    if kind == "flat":
        slope = 0.0
    return kind, slope, ground, max(0, seed)


def replay_config(cfg: Config) -> Config:
    """The replay runs its control step at the simulator's full rate (commands held per step)."""
    return config_from_dict({"expert": {"control_rate_hz": float(PHYSICS_HZ)}}, cfg)


def replay(
    path: str | Path, cfg: Config, backend: str = "kinematic", until_ns: int | None = None
) -> tuple[SimRecord, LogDrive]:
    """The twin of the run at ``path``: a ``SimRecord`` on the log's clock and pose (up to
    ``until_ns`` on the log's clock when given: a fit's training part)."""
    if backend not in BACKENDS:
        raise ScenarioError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}")
    if backend == "physics" and cfg.drive.kind != "tracked":
        raise ScenarioError(
            f"the physics backend models tracked vehicles on soil; {cfg.drive.vehicle} is a "
            f"{cfg.drive.kind} drive: use --backend kinematic"
        )
    log = read_drive(path, cfg)
    rcfg = replay_config(cfg)
    end = log.end_ns if until_ns is None else max(log.start_ns + 1_000_000_000, min(log.end_ns, until_ns))
    duration = (end - log.start_ns) / 1e9
    kind, slope, ground, seed = ground_of(log.meta)
    sc = Scenario(
        name=f"replay-{log.run_id}",
        condition=0,
        slope_kind=kind,
        slope_deg=slope,
        seed=seed,
        obstacles=(),
        goal_x_m=1e9,
        initial_speed_mps=log.speed0,
        timeout_s=duration,
        ground=ground,
    )
    ctl = ReplayController(log)
    if backend == "kinematic":
        from sims.kinematic import run_kinematic  # noqa: PLC0415

        rec = run_kinematic(sc, rcfg, ctl)
    else:
        from sims.physics import run_physics  # noqa: PLC0415
        from sims.scenario import terrain_for  # noqa: PLC0415

        rec = run_physics(sc, terrain_for(sc), rcfg, ctl)
    _to_log_frame(rec, log)
    drive = Drive.of(cfg)
    rec.run_id = f"{log.run_id}-twin-{backend}"
    rec.scenario = {**rec.scenario, "backend": backend, "name": sc.name}
    rec.extra_meta = {
        "replay_of": log.run_id,
        "twin": log.run_id,
        "replay_source": str(log.path),
        "replay_commands": log.source,
        "vehicle": cfg.drive.vehicle,
        "drive_kind": cfg.drive.kind,
        "drive_params": json.dumps(drive.params(), sort_keys=True),
        "soil": json.dumps(asdict(cfg.soil), sort_keys=True),
        "wheel_radius_m": repr(cfg.drive_wheel_radius_m),
    }
    return rec, log


def _to_log_frame(rec: SimRecord, log: LogDrive) -> None:
    """Move a replay's record onto the log's clock and start pose (in place)."""
    shift = log.start_ns - SIM_EPOCH_NS
    for name in ("imu_t", "wheel_t", "cmd_t", "odom_t", "decision_t", "stab_t"):
        setattr(rec, name, getattr(rec, name) + shift)
    rec.sonar_t = [t + shift for t in rec.sonar_t]
    if not rec.odom_t.size:
        return
    x0, y0, yaw0 = log.pose0
    q = rec.odom_quat[0]
    turn = yaw0 - float(yaw_of(*(np.array([v]) for v in q))[0])  # the twin's start heading -> the log's
    c, s = math.cos(turn), math.sin(turn)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    start = rec.odom_pos[0] * np.array([1.0, 1.0, 0.0])
    rec.odom_pos = (rec.odom_pos - start) @ rot.T + np.array([x0, y0, 0.0])
    half = np.array([0.0, 0.0, math.sin(0.5 * turn), math.cos(0.5 * turn)])
    rec.odom_quat = _qmul(half, rec.odom_quat)
    rec.imu_quat = _qmul(half, rec.imu_quat)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a * b for one quaternion ``a`` and many ``b`` (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    return np.column_stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


@dataclass(frozen=True)
class Twin:
    """A twin written: where, of which run, driven by how many of its commands over how long."""

    twin: str
    run_id: str
    replay_of: str
    commands: str  # the commands' source stream
    commands_count: int
    start_ns: int
    duration_s: float
    vehicle: str
    backend: str
    drive_params: dict[str, Any]


def write_twin(path: str | Path, cfg: Config, out: str | Path, backend: str = "kinematic") -> Twin:
    """Replay the run at ``path`` and write the twin's contract MCAP to ``out`` (never over the run)."""
    if Path(out).resolve() == Path(path).resolve():
        raise TwinError(f"{out}: the twin must not overwrite the run it replays; give another file")
    rec, log = replay(path, cfg, backend)
    dest = write_sim_run(rec, out, cfg)
    return Twin(
        twin=str(dest),
        run_id=rec.run_id,
        replay_of=log.run_id,
        commands=log.source,
        commands_count=int(log.t_ns.size),
        start_ns=log.start_ns,
        duration_s=(log.end_ns - log.start_ns) / 1e9,
        vehicle=cfg.drive.vehicle,
        backend=backend,
        drive_params=Drive.of(cfg).params(),
    )


__all__ = ["BACKENDS", "LogDrive", "ReplayController", "Twin", "TwinError", "read_drive", "replay", "write_twin"]
