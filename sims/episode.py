"""One closed-loop episode, whatever moves the vehicle: the sensor schedule, the controller step,
the recording and the termination, for the physics and the kinematic backends alike.

A backend (:class:`Backend`) says what the vehicle and its sensors read at a step and moves the
vehicle on; :func:`run_episode` decides when each sensor samples (at its rate, on the 100 Hz
physics clock), computes the online DSE, asks the controller at the control rate, records
every topic, and ends the run (collision, rollover, goal, stall, timeout). The seeded noise
generator is the backend's, drawn in the same order on every run: IMU first, then the sonars.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from ingest.simrun import SimRecord
from sims.record import PHYSICS_HZ, SIM_EPOCH_NS, Episode, Recorder, every, sonar_reading
from sims.scenario import Scenario
from workbench.core import stability
from workbench.core.config import Config, G
from workbench.core.controller import Controller, Observation
from workbench.core.features import onboard_slope, signed_slope_rad

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Backend(Protocol):
    """What moves the vehicle. ``sense`` is called first at every step; the other readings are
    of that step's state."""

    rng: np.random.Generator  # the run's seeded noise
    slope_signed: float  # the ground's slope with Table VI's sign, deg
    heading0: float  # the course to keep and return to, rad
    rollover_deg: float  # the run's rollover limit (recorded with the run)
    ends_on_rollover: bool  # whether a tilt beyond it ends the run (a plane cannot tip the kinematic vehicle)
    stall_back_m: float | None  # sliding back this far ends a run (None: never)

    def sense(self) -> None:
        """Read the state of this step (pose, velocities)."""

    def imu(self, t_ns: int, dt_s: float) -> tuple[Quat, Vec3, Vec3, Vec3, float]:
        """The IMU sample at ``t_ns``, ``dt_s`` after the last: (orientation, gyro, specific force,
        the online angular accelerations, the tilt in rad)."""
        ...

    def sonar(self, due: list[int]) -> list[float]:
        """The nearest echo of each sonar group's cone, m (inf: none); only the groups ``due``
        are read."""
        ...

    def attitude(self) -> Vec3:
        """(roll, pitch, yaw) as the vehicle knows them, rad."""
        ...

    def wheel_speeds(self) -> tuple[float, float]:
        """The drive-wheel speeds the controller sees, rad/s."""
        ...

    def sample_wheels(self, k: int) -> tuple[float, float]:
        """The wheel-speed sensors' sample at step ``k`` (recorded on /tracks/state), rad/s."""
        ...

    def odom(self) -> tuple[Vec3, Quat, Vec3, Vec3]:
        """(position, orientation, body velocity, body angular velocity) for /odom."""
        ...

    def clearance(self) -> float:
        """The smallest distance to an obstacle now, m (inf: none near)."""
        ...

    def progress(self) -> float:
        """How far along the course the vehicle is, m."""
        ...

    def advance(self, cmd: tuple[float, float], dt_s: float) -> float:
        """Drive toward ``cmd`` (left, right drive-wheel speeds, rad/s) for ``dt_s``; the path
        length covered, m."""
        ...

    def lateral(self) -> float:
        """The final distance from the course line, m."""
        ...


def run_episode(backend: Backend, scenario: Scenario, cfg: Config, ctl: Controller) -> SimRecord:
    """Drive ``scenario`` with ``ctl`` on ``backend``."""
    dt = 1.0 / PHYSICS_HZ
    dt_ns = 1_000_000_000 // PHYSICS_HZ
    groups = cfg.sensors.sonar.groups()
    every_imu = every(cfg.sensors.imu.rate_hz)
    every_sonar = [every(g.rate_hz) for g in groups]
    every_wheel = every(cfg.sensors.wheel_rate_hz)
    every_odom = every(cfg.sensors.odom_rate_hz)
    every_ctl = every(cfg.expert.control_rate_hz)
    # the sonar groups due at each step, over one period of all their rates
    period = math.lcm(*every_sonar)
    sonar_due = [[g for g, e in enumerate(every_sonar) if j % e == 0] for j in range(period)]
    dse = stability.dse_sampler(cfg.stability, cfg.vehicle)
    w0 = scenario.initial_speed_mps / cfg.drive_wheel_radius_m
    cmd = (w0, w0)
    ctl.reset(backend.heading0)
    rec = Recorder(groups)
    latest = [math.inf] * 5
    accel: Vec3 = (0.0, 0.0, G)
    gyro: Vec3 = (0.0, 0.0, 0.0)
    last_dse = dse_max = tilt_max = 0.0
    min_clear = math.inf
    path = 0.0
    ended = "timeout"
    k = 0
    for k in range(int(scenario.timeout_s * PHYSICS_HZ) + 1):
        t_ns = SIM_EPOCH_NS + k * dt_ns
        backend.sense()
        if k % every_imu == 0:
            q, gyro, accel, alpha, tilt = backend.imu(t_ns, every_imu * dt)
            rec.imu(t_ns, q, gyro, accel)
            last_dse = dse(accel, alpha, backend.slope_signed)
            dse_max = max(dse_max, last_dse)
            tilt_max = max(tilt_max, tilt)
        due = sonar_due[k % period]
        if due:
            best = backend.sonar(due)
            for g in due:
                latest[g] = sonar_reading(best[g], groups[g], backend.rng)
                rec.sonar(g, t_ns, latest[g])
        if k % every_ctl == 0:
            roll, pitch, yaw = backend.attitude()
            ranges = (latest[0], latest[1], latest[2], latest[3], latest[4])
            slope = math.degrees(signed_slope_rad(*onboard_slope(roll, pitch)))  # on board, not the terrain's
            obs = Observation(t_ns, ranges, roll, pitch, yaw, slope, accel, gyro, backend.wheel_speeds(), last_dse)
            out = ctl.step(obs)
            cmd = (out.omega_l, out.omega_r)
            rec.command(t_ns, out, ranges)
        if k % every_wheel == 0:
            rec.wheels(t_ns, *backend.sample_wheels(k))
        if k % every_odom == 0:
            rec.odom(t_ns, *backend.odom())
            min_clear = min(min_clear, backend.clearance())
            if min_clear <= 0.0:
                ended = "collision"
                break
            if backend.ends_on_rollover and math.degrees(tilt_max) > backend.rollover_deg:
                ended = "rollover"
                break
        progress = backend.progress()
        if progress >= scenario.goal_x_m:
            ended = "success"
            break
        if backend.stall_back_m is not None and progress < -backend.stall_back_m:
            ended = "stall"
            break
        path += backend.advance(cmd, dt)
    ep = Episode(ended, min_clear, dse_max, math.degrees(tilt_max), k * dt, path, backend.lateral())
    return rec.finish(scenario, cfg, backend.slope_signed, ep, backend.rollover_deg)


__all__ = ["Backend", "run_episode"]
