"""What both run backends share: sensor noise models, the per-topic recorder, outcome classes."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ingest.simrun import SimRecord
from sims.scenario import Scenario
from workbench.core import stability
from workbench.core.config import Config, SonarGroup
from workbench.core.controller import TrackCommand
from workbench.core.errors import ScenarioError

SIM_EPOCH_NS = 1_700_000_000 * 1_000_000_000  # log times of simulated runs start here
OUTCOMES = ("success", "collision", "clearance", "rollover", "instability", "stall", "timeout", "off_course")
PHYSICS_HZ = 100  # the step rate of both backends: every sensor and the controller run on a divisor of it


def every(rate_hz: float) -> int:
    """Steps between two samples of a sensor (or controller) at ``rate_hz``."""
    return max(1, round(PHYSICS_HZ / rate_hz))


def check_rates(cfg: Config) -> None:
    """Refuse a rate the backends cannot honour: above the step rate, or not a divisor of it
    (it would silently run at another rate)."""
    rates = [("sensors.imu.rate_hz", cfg.sensors.imu.rate_hz)]
    rates += [
        (f"sensors.sonar.{g}.rate_hz", grp.rate_hz) for g, grp in zip("abcde", cfg.sensors.sonar.groups(), strict=True)
    ]
    rates += [
        ("sensors.wheel_rate_hz", cfg.sensors.wheel_rate_hz),
        ("sensors.odom_rate_hz", cfg.sensors.odom_rate_hz),
        ("expert.control_rate_hz", cfg.expert.control_rate_hz),
    ]
    for key, rate in rates:
        if rate > PHYSICS_HZ:
            raise ScenarioError(
                f"{key} = {rate:g} Hz is above the simulator's {PHYSICS_HZ} Hz step rate: it cannot be sampled"
            )
        steps = PHYSICS_HZ / rate
        if abs(steps - round(steps)) > 1e-6:
            raise ScenarioError(
                f"{key} = {rate:g} Hz would run at {PHYSICS_HZ / round(steps):g} Hz: use a rate that divides "
                f"{PHYSICS_HZ} Hz (100, 50, 25, 20, 10, 5, ...)"
            )


def sonar_reading(distance: float, grp: SonarGroup, rng: np.random.Generator) -> float:
    """A fused group range from the true distance: limits, dropouts (inf = no echo), noise."""
    if distance > grp.max_range_m or rng.random() < grp.dropout_prob:
        return math.inf
    return max(grp.min_range_m, distance + float(rng.normal(0.0, grp.noise_std_m)))


def cone_angles(grp: SonarGroup, rays: int) -> list[float]:
    """Yaw offsets (rad) of the rays of one group's cone, spread across its beam width."""
    half = math.radians(0.5 * grp.beam_width_deg)
    return [math.radians(grp.yaw_deg) + (-half + 2 * half * i / (rays - 1) if rays > 1 else 0.0) for i in range(rays)]


@dataclass
class Recorder:
    """Collects every topic of a run as lists, then builds the ``SimRecord``."""

    groups: tuple[SonarGroup, ...]
    imu_t: list[int] = field(default_factory=list)
    imu_q: list[tuple[float, float, float, float]] = field(default_factory=list)
    imu_w: list[tuple[float, float, float]] = field(default_factory=list)
    imu_a: list[tuple[float, float, float]] = field(default_factory=list)
    son_t: list[list[int]] = field(default_factory=lambda: [[] for _ in range(5)])
    son_r: list[list[float]] = field(default_factory=lambda: [[] for _ in range(5)])
    wh_t: list[int] = field(default_factory=list)
    wh_s: list[tuple[float, float]] = field(default_factory=list)
    cmd_t: list[int] = field(default_factory=list)
    cmd_s: list[tuple[float, float]] = field(default_factory=list)
    od_t: list[int] = field(default_factory=list)
    od_p: list[tuple[float, float, float]] = field(default_factory=list)
    od_q: list[tuple[float, float, float, float]] = field(default_factory=list)
    od_lin: list[tuple[float, float, float]] = field(default_factory=list)
    od_ang: list[tuple[float, float, float]] = field(default_factory=list)
    de_rows: list[tuple[int, int, float, float, float, str]] = field(default_factory=list)
    de_rg: list[tuple[float, ...]] = field(default_factory=list)

    def imu(
        self,
        t: int,
        quat: tuple[float, float, float, float],
        gyro: tuple[float, float, float],
        accel: tuple[float, float, float],
    ) -> None:
        self.imu_t.append(t)
        self.imu_q.append(quat)
        self.imu_w.append(gyro)
        self.imu_a.append(accel)

    def sonar(self, g: int, t: int, r: float) -> None:
        self.son_t[g].append(t)
        self.son_r[g].append(r)

    def wheels(self, t: int, wl: float, wr: float) -> None:
        self.wh_t.append(t)
        self.wh_s.append((wl, wr))

    def command(self, t: int, cmd: TrackCommand, ranges: tuple[float, ...]) -> None:
        self.cmd_t.append(t)
        self.cmd_s.append((cmd.omega_l, cmd.omega_r))
        d = cmd.decision
        if d is None:
            self.de_rows.append((0, 0, 0.0, 0.0, 1.0, "learned"))
        else:
            self.de_rows.append(
                (d.condition, d.group_mask, d.theta_m_deg, d.heading_target_deg, d.speed_scale, d.phase)
            )
        self.de_rg.append(ranges)

    def odom(
        self,
        t: int,
        pos: tuple[float, float, float],
        quat: tuple[float, float, float, float],
        lin: tuple[float, float, float],
        ang: tuple[float, float, float],
    ) -> None:
        self.od_t.append(t)
        self.od_p.append(pos)
        self.od_q.append(quat)
        self.od_lin.append(lin)
        self.od_ang.append(ang)

    def finish(
        self, scenario: Scenario, config: Config, slope_signed: float, ep: Episode, rollover_deg: float
    ) -> SimRecord:
        """The record, its outcome classified from the episode and the logged DSE."""

        def arr(a: list[Any], width: int) -> np.ndarray:
            return np.array(a, dtype=np.float64).reshape(-1, width)

        t = np.array(self.imu_t, dtype=np.int64)
        gyro, accel = arr(self.imu_w, 3), arr(self.imu_a, 3)
        alpha = stability.angular_acceleration(t, gyro)
        j = stability.judge(accel, alpha, slope_signed, config.stability, config.vehicle)
        rows = self.de_rows
        rec = SimRecord(
            run_id="",
            scenario=scenario.to_dict(),
            outcome="",
            metrics={},
            imu_t=t,
            imu_quat=arr(self.imu_q, 4),
            imu_gyro=gyro,
            imu_accel=accel,
            sonar_t=[np.array(x, dtype=np.int64) for x in self.son_t],
            sonar_range=[np.array(x, dtype=np.float64) for x in self.son_r],
            wheel_t=np.array(self.wh_t, dtype=np.int64),
            wheel_speed=arr(self.wh_s, 2),
            cmd_t=np.array(self.cmd_t, dtype=np.int64),
            cmd_speed=arr(self.cmd_s, 2),
            odom_t=np.array(self.od_t, dtype=np.int64),
            odom_pos=arr(self.od_p, 3),
            odom_quat=arr(self.od_q, 4),
            odom_lin=arr(self.od_lin, 3),
            odom_ang=arr(self.od_ang, 3),
            decision_t=np.array(self.cmd_t, dtype=np.int64),
            decision_condition=np.array([r[0] for r in rows], dtype=np.uint8),
            decision_mask=np.array([r[1] for r in rows], dtype=np.uint8),
            decision_theta=np.array([r[2] for r in rows], dtype=np.float64),
            decision_target=np.array([r[3] for r in rows], dtype=np.float64),
            decision_scale=np.array([r[4] for r in rows], dtype=np.float64),
            decision_phase=[r[5] for r in rows],
            decision_ranges=arr(self.de_rg, 5),
            stab_t=t,
            stab_dse=j.dse,
            stab_terms=j.terms,
            stab_slope=np.full(t.size, slope_signed),
            stab_factor=j.factor,
            stab_exceeded=j.exceeded,
            stab_over=j.over,
            sonar_fov=[math.radians(g.beam_width_deg) for g in self.groups],
            sonar_limits=[(g.min_range_m, g.max_range_m) for g in self.groups],
        )
        dse_top = max(float(j.dse.max()) if j.dse.size else 0.0, ep.dse_max_online)
        rec.outcome = classify_outcome(
            ep.ended,
            ep.min_clearance_m,
            dse_top,
            ep.tilt_max_deg,
            config,
            rollover_deg,
            ep.lateral_m,
            scenario.goal_tolerance_m,
        )
        rec.metrics = {
            **Outcome(rec.outcome, ep.min_clearance_m, dse_top, ep.time_s, ep.path_length_m).metrics(),
            # the two estimates dse_max is the larger of: the /stability topic's (every IMU sample,
            # the centred differentiator 'analyze stability' uses) and the on-board one the loop
            # judged as it ran (the same samples, a trailing window: no future samples)
            "dse_max_logged": round(float(j.dse.max()) if j.dse.size else 0.0, 6),
            "dse_max_online": round(float(ep.dse_max_online), 6),
            "lateral_m": round(float(ep.lateral_m), 6),
        }
        return rec


@dataclass(frozen=True)
class Episode:
    """How an episode's loop ended, and what it measured along the way."""

    ended: str  # success | collision | rollover | stall | timeout, as the loop saw it
    min_clearance_m: float
    dse_max_online: float
    tilt_max_deg: float
    time_s: float
    path_length_m: float
    lateral_m: float = 0.0  # distance from the course line where the run ended


@dataclass(frozen=True)
class Outcome:
    outcome: str  # one of OUTCOMES
    min_clearance_m: float
    dse_max: float
    time_s: float
    path_length_m: float

    def metrics(self) -> dict[str, float]:
        return {
            "min_clearance_m": round(float(self.min_clearance_m), 6),
            "dse_max": round(float(self.dse_max), 6),
            "time_s": round(float(self.time_s), 6),
            "path_length_m": round(float(self.path_length_m), 6),
        }


def classify_outcome(
    ended: str,
    min_clear: float,
    dse_max: float,
    tilt_max_deg: float,
    config: Config,
    rollover_deg: float,
    lateral_m: float = 0.0,
    goal_tolerance_m: float | None = None,
) -> str:
    """Final outcome: contact and rollover end a run; a finished run may still fail on q, the
    DSE, or (with a goal region) by ending further than ``goal_tolerance_m`` from the course line."""
    if ended in ("collision", "rollover", "stall", "timeout"):
        return ended
    if tilt_max_deg > rollover_deg:
        return "rollover"
    if min_clear < config.expert.safety_margin_m:
        return "clearance"
    if dse_max > config.stability.dse_critical:
        return "instability"
    if goal_tolerance_m is not None and abs(lateral_m) > goal_tolerance_m:
        return "off_course"
    return "success"
