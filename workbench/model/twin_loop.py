"""A learned driver in closed loop with a fitted twin, from held-out episodes' start states.

For each episode of a data set's held-out split, the first ``window`` recorded steps fill the
model's window; from there the model drives the twin (``workbench twin fit``'s vehicle: the
drive model of ``workbench.core.drive`` with its fitted lag, gain and track width), one control
step at a time, and the twin's own state gives the next observation. The recorded path is the
recorded speed and yaw rate integrated from the same start; beside it, the twin replaying the
recorded commands from that start (what the twin alone departs, the floor of the comparison).
Reported per episode: how far the position (m) and the heading (deg) depart from the recorded
run, at the end and at most.

Only observations the twin computes can close the loop: centre speed and yaw rate (odometry,
the gyro's z), wheel speeds; a data set with others (a LaserScan, the specific force, the paper's
sonar inputs) is refused, naming them. Actions: a commanded twist (``/cmd_vel``; through the
vehicle's command separation) or drive-wheel speeds (``/tracks/cmd``).
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import torch

from analysis.dataset import read_info
from sims.record import PHYSICS_HZ
from workbench.core.config import vehicle_config
from workbench.core.drive import Drive
from workbench.core.kinematics import integrate, inverse
from workbench.model.checkpoint import ModelError, check_features, load

# (topic, field, element) of an observation -> the twin's quantity
STATE = {
    ("/odom", "twist.twist.linear.x", None): "v",
    ("/odom", "twist.twist.angular.z", None): "w",
    ("/imu", "angular_velocity.z", None): "w",
    ("/joint_states", "velocity", 0): "wl",
    ("/joint_states", "velocity", 1): "wr",
    ("/tracks/state", "velocity", 0): "wl",
    ("/tracks/state", "velocity", 1): "wr",
}
ACTION = {
    ("/cmd_vel", "twist.linear.x", None): "v",
    ("/cmd_vel", "twist.angular.z", None): "w",
    ("/tracks/cmd", "velocity", 0): "wl",
    ("/tracks/cmd", "velocity", 1): "wr",
}
_SOURCE = re.compile(r"(?P<topic>/\S+) (?P<field>[A-Za-z0-9_.]+)(?:\[(?P<index>\d+)\])?")


def _key(source: str) -> tuple[str, str, int | None] | None:
    m = _SOURCE.fullmatch(source or "")
    if m is None:
        return None
    return m["topic"], m["field"], None if m["index"] is None else int(m["index"])


@dataclass(frozen=True)
class EpisodeLoop:
    episode: str
    steps: int  # closed-loop steps driven
    seconds: float
    path_m: float  # length of the recorded path over those steps
    model_end_m: float  # position error at the end, model driving the twin
    model_max_m: float
    model_end_heading_deg: float
    model_max_heading_deg: float
    replay_end_m: float  # the twin replaying the recorded commands
    replay_max_m: float
    replay_end_heading_deg: float
    replay_max_heading_deg: float


@dataclass(frozen=True)
class TwinLoopResult:
    checkpoint: str
    dataset: str
    vehicle: str
    split: str
    window: int
    rate_hz: float
    episodes: list[EpisodeLoop]
    skipped: dict[str, str]  # episode -> why it was not driven

    def to_json(self) -> dict[str, Any]:
        rows = [{k: round(v, 4) if isinstance(v, float) else v for k, v in asdict(e).items()} for e in self.episodes]
        med = {
            k: round(float(np.median([r[k] for r in rows])), 4)
            for k in rows[0]
            if k not in ("episode", "steps") and isinstance(rows[0][k], float)
        }
        return {**{k: v for k, v in asdict(self).items() if k != "episodes"}, "table": rows, "median": med}


def _mapping(names: list[str], columns: dict[str, Any], table: dict[Any, str], what: str, where: str) -> list[str]:
    out, bad = [], []
    for n in names:
        key = _key(str(columns.get(n, {}).get("source", "")))
        if key is None or key not in table:
            bad.append(f"{n} ({columns.get(n, {}).get('source', 'unknown source')})")
        else:
            out.append(table[key])
    if bad:
        raise ModelError(
            f"{where}: the twin cannot compute {what} {', '.join(bad)}; export a data set whose "
            "observations are speeds, yaw rates and wheel speeds (examples/datasets/turtlebot3-twin.toml)"
        )
    return out


def _integrate(v: np.ndarray, w: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions ``(n + 1, 2)`` and headings ``(n + 1,)`` from the origin, each step along the arc
    of its speed and yaw rate held for ``dt`` (``workbench.core.kinematics.integrate``)."""
    pose = [(0.0, 0.0, 0.0)]
    for vk, wk in zip(v.tolist(), w.tolist(), strict=True):
        pose.append(integrate(*pose[-1], vk, wk, dt))
    a = np.asarray(pose)
    return a[:, :2], a[:, 2]


def _errors(xy: np.ndarray, psi: np.ndarray, ref_xy: np.ndarray, ref_psi: np.ndarray) -> tuple[float, ...]:
    d = np.hypot(*(xy - ref_xy).T)
    h = np.degrees(np.abs((psi - ref_psi + math.pi) % (2 * math.pi) - math.pi))
    return float(d[-1]), float(d.max()), float(h[-1]), float(h.max())


@dataclass(frozen=True)
class _Loop:
    """One episode's closed loop: the model (or recorded commands) drives the twin's wheels."""

    policy: Any
    drive: Drive
    separation: float
    obs: list[str]
    act: list[str]
    dt: float
    sub: int

    def wheels_cmd(self, a: np.ndarray) -> tuple[float, float]:
        d = dict(zip(self.act, a.tolist(), strict=True))
        return inverse(d["v"], d["w"], self.drive.radius, self.separation) if "v" in d else (d["wl"], d["wr"])

    def run(
        self, x: np.ndarray, commands: np.ndarray | None, window: int, w0: tuple[float, float]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Path and heading from step ``window - 1`` on: the model's window starts with the
        record's first steps, then holds the twin's own state; ``commands``: replay these instead."""
        wl, wr = w0
        hist = x[:window].copy()
        vs, ws = [], []
        step, h = self.drive.step, self.dt / self.sub
        for k in range(window - 1, x.shape[0] - 1):
            if commands is None:
                with torch.inference_mode():
                    a = self.policy(torch.from_numpy(hist[None].astype(np.float32))).numpy()[0]
            else:
                a = commands[k]
            cl, cr = self.wheels_cmd(np.asarray(a, dtype=np.float64))
            for _ in range(self.sub):
                wl, wr = step(wl, cl, h), step(wr, cr, h)
            v, w = self.drive.motion(wl, wr)
            vs.append(v)
            ws.append(w)
            state = {"v": v, "w": w, "wl": wl, "wr": wr}
            hist = np.vstack([hist[1:], [state[q] for q in self.obs]])
        return _integrate(np.asarray(vs), np.asarray(ws), self.dt)


def evaluate(checkpoint: str | Path, vehicle: str | Path, dataset: str | Path, split: str = "test") -> TwinLoopResult:
    ck = load(checkpoint)
    folder = Path(dataset)
    info = read_info(folder)
    check_features(ck, info, str(folder))
    feats, targets = list(info["features"]), list(info["targets"])
    cols = info["columns"]
    obs = _mapping(feats, cols, STATE, "the observation(s)", str(folder))
    act = _mapping(targets, cols, ACTION, "the action(s)", str(folder))
    if not ({"v", "w"} <= set(obs) or {"wl", "wr"} <= set(obs)):
        raise ModelError(
            f"{folder}: the recorded path needs speed and yaw rate (or both wheel speeds) among the observations"
        )
    if sorted(act) not in (["v", "w"], ["wl", "wr"]):
        raise ModelError(f"{folder}: the actions must be a twist (speed, yaw rate) or both drive-wheel speeds")
    cfg = vehicle_config(vehicle)
    drive = Drive.of(cfg)
    rate = float(info["rate_hz"])
    dt = 1.0 / rate
    sub = max(1, round(PHYSICS_HZ / rate))
    window = int(info["window"])
    part = pl.read_parquet(folder / info["files"]["sets"]["pooled"][split])
    key = "episode_id" if "episode_id" in part.columns else "run_id"
    loop = _Loop(ck.policy(), drive, float(cfg.command_separation_m), obs, act, dt, sub)
    out = []
    skipped: dict[str, str] = {}
    for eid in part[key].unique(maintain_order=True).to_list():
        ep = part.filter(pl.col(key) == eid).sort("step")
        x = ep.select(feats).to_numpy().astype(np.float64)
        y = ep.select(targets).to_numpy().astype(np.float64)
        why = (
            f"{ep.height} steps, not more than the {window}-step window"
            if ep.height <= window
            else "steps dropped inside it (the record has gaps)"
            if (np.diff(ep["step"].to_numpy()) != 1).any()
            else "masked steps (a stream missing)"
            if not (np.isfinite(x).all() and np.isfinite(y).all())
            else ""
        )
        if why:
            skipped[str(eid)] = why
            continue
        rec = {q: x[:, obs.index(q)] for q in set(obs)}
        if "v" in rec and "w" in rec:
            v_rec, w_rec = rec["v"], rec["w"]
        else:
            v_rec, w_rec = drive.body(np.column_stack([rec["wl"], rec["wr"]]))
        k0 = window - 1  # the start: the last step the model's first window holds
        ref_xy, ref_psi = _integrate(v_rec[k0:-1], w_rec[k0:-1], dt)
        if "wl" in rec and "wr" in rec:
            w0 = (float(rec["wl"][k0]), float(rec["wr"][k0]))
        else:  # the wheel speeds that give the recorded motion
            keep = max(1e-9, 1.0 - drive.slip)
            wl, wr = inverse(float(v_rec[k0]) / keep, float(w_rec[k0]) / keep, drive.radius, drive.width)
            w0 = (wl, wr)
        m_xy, m_psi = loop.run(x, None, window, w0)
        r_xy, r_psi = loop.run(x, y, window, w0)
        n = ep.height - 1 - k0
        out.append(
            EpisodeLoop(
                str(eid),
                n,
                round(n * dt, 3),
                float(np.sum(np.abs(v_rec[k0:-1])) * dt),
                *_errors(m_xy, m_psi, ref_xy, ref_psi),
                *_errors(r_xy, r_psi, ref_xy, ref_psi),
            )
        )
    if not out:
        why = "; ".join(f"{k}: {v}" for k, v in list(skipped.items())[:3])
        raise ModelError(f"{folder}: no episode of the {split} split can drive the twin ({why})")
    return TwinLoopResult(str(ck.path), str(folder), str(vehicle), split, window, rate, out, skipped)
