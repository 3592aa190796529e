"""The kinematic run backend: a controller drives the Eq. (1) model through a scripted encounter.

No forces: the chassis follows the drive-wheel speeds through the actuator model of
``workbench.core.drive`` (the paper's vehicle: no lag, no slip, the drive's speed and
acceleration limits) on a plane tilted as the scenario says. Sensors are modelled
geometrically with seeded noise: sonar cones ray-cast in the plane, an IMU that measures the
specific force (gravity included) and the yaw rate, drive-wheel speed sensors. It is the fast
backend for tests and the demo; the physics backend (pybullet) replaces it for credible data.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ingest.simrun import SimRecord
from sims.geometry import clearance, euler_zyx, footprint, quat_from_matrix, ray_distance
from sims.record import PHYSICS_HZ, SIM_EPOCH_NS, Episode, Recorder, cone_angles, every, sonar_reading
from sims.scenario import Scenario
from workbench.core import stability
from workbench.core.config import Config, G
from workbench.core.controller import Controller, Observation
from workbench.core.drive import Drive
from workbench.core.errors import ScenarioError
from workbench.core.expert import ExpertController
from workbench.core.kinematics import integrate

RAYS_PER_CONE = 5
ROLLOVER_DEG = 45.0


def run_kinematic(scenario: Scenario, config: Config | None = None, controller: Controller | None = None) -> SimRecord:
    """Run one closed-loop episode and return its record (nothing is written here)."""
    cfg = config or Config()
    ctl = controller or ExpertController(cfg)
    frame = scenario.frame
    rng = np.random.default_rng([scenario.seed, scenario.condition, 7])
    dt = 1.0 / PHYSICS_HZ
    dt_ns = 1_000_000_000 // PHYSICS_HZ
    r = cfg.drive_wheel_radius_m
    drive = Drive.of(cfg)
    groups = cfg.sensors.sonar.groups()
    imu = cfg.sensors.imu
    obstacles = list(scenario.obstacles)
    length, body_w = cfg.vehicle.chassis_length_m, cfg.vehicle.body_width_m

    # Start: must not overlap an obstacle.
    start_clear = min((clearance(footprint(0.0, 0.0, 0.0, length, body_w), o) for o in obstacles), default=math.inf)
    if start_clear <= 0:
        raise ScenarioError(f"scenario {scenario.name}: an obstacle overlaps the start pose; move it")

    x = y = theta = 0.0
    w0 = scenario.initial_speed_mps / r
    wl = wr = w0
    cmd = (w0, w0)
    ctl.reset(0.0)

    every_imu = every(imu.rate_hz)
    every_sonar = [every(g.rate_hz) for g in groups]
    every_wheel = every(cfg.sensors.wheel_rate_hz)
    every_odom = every(cfg.sensors.odom_rate_hz)
    every_ctl = every(cfg.expert.control_rate_hz)
    cones = [cone_angles(g, RAYS_PER_CONE) for g in groups]
    rec = Recorder(groups)
    latest = [math.inf] * 5
    gyro_hist: deque[tuple[int, float]] = deque(maxlen=5)
    last_accel = (0.0, 0.0, G)
    last_gyro = (0.0, 0.0, 0.0)
    last_dse = dse_max = tilt_max = 0.0
    min_clear = math.inf
    path = 0.0
    ended = "timeout"
    v_prev = scenario.initial_speed_mps
    slope_signed = frame.signed_slope_deg
    dse = stability.dse_sampler(cfg.stability, cfg.vehicle)
    k = 0
    for k in range(int(scenario.timeout_s * PHYSICS_HZ) + 1):
        t_ns = SIM_EPOCH_NS + k * dt_ns
        rot = frame.rotation(theta)
        v, yaw_rate = drive.motion(wl, wr)

        if k % every_imu == 0:
            accel_world = (v - v_prev) / dt * rot[:, 0] + v * yaw_rate * rot[:, 1]
            f_body = (
                rot.T @ (accel_world + np.array([0.0, 0.0, G]))
                + rng.normal(0.0, imu.accel_noise_std, 3)
                + imu.accel_bias
            )
            gyro = np.array([0.0, 0.0, yaw_rate]) + rng.normal(0.0, imu.gyro_noise_std, 3) + imu.gyro_bias
            last_accel = (float(f_body[0]), float(f_body[1]), float(f_body[2]))
            last_gyro = (float(gyro[0]), float(gyro[1]), float(gyro[2]))
            rec.imu(t_ns, quat_from_matrix(rot), last_gyro, last_accel)
            gyro_hist.append((t_ns, last_gyro[2]))
            roll_i, pitch_i, _ = euler_zyx(rot)
            tilt_max = max(tilt_max, abs(roll_i), abs(pitch_i))
            # Online angular acceleration (causal least-squares slope) for the stability judgment.
            alpha_z = stability.slope_of([(h[0] - t_ns) / 1e9 for h in gyro_hist], [h[1] for h in gyro_hist])
            last_dse = dse(last_accel, (0.0, 0.0, alpha_z), slope_signed)
            dse_max = max(dse_max, last_dse)

        for g, grp in enumerate(groups):
            if k % every_sonar[g]:
                continue
            c, s = math.cos(theta), math.sin(theta)
            ox, oy = x + c * grp.x_m - s * grp.y_m, y + s * grp.x_m + c * grp.y_m
            best = min(ray_distance(ox, oy, math.cos(theta + a), math.sin(theta + a), obstacles) for a in cones[g])
            latest[g] = sonar_reading(best, grp, rng)
            rec.sonar(g, t_ns, latest[g])

        if k % every_ctl == 0:
            roll, pitch, _ = euler_zyx(rot)
            ranges = (latest[0], latest[1], latest[2], latest[3], latest[4])
            obs = Observation(t_ns, ranges, roll, pitch, theta, slope_signed, last_accel, last_gyro, (wl, wr), last_dse)
            out = ctl.step(obs)
            cmd = (out.omega_l, out.omega_r)
            rec.command(t_ns, out, ranges)

        if k % every_wheel == 0:
            rec.wheels(t_ns, wl, wr)
        if k % every_odom == 0:
            p = frame.world(x, y)
            rec.odom(
                t_ns,
                (float(p[0]), float(p[1]), float(p[2])),
                quat_from_matrix(rot),
                (v, 0.0, 0.0),
                (0.0, 0.0, yaw_rate),
            )
            cl = min((clearance(footprint(x, y, theta, length, body_w), o) for o in obstacles), default=math.inf)
            min_clear = min(min_clear, cl)
            if cl <= 0:
                ended = "collision"
                break
        if x >= scenario.goal_x_m:
            ended = "success"
            break

        # Actuators (workbench.core.drive: gain, lag, rate and speed limits), then the exact arc.
        wl, wr = drive.step(wl, cmd[0], dt), drive.step(wr, cmd[1], dt)
        v_prev = v
        v, yaw_rate = drive.motion(wl, wr)
        x, y, theta = integrate(x, y, theta, v, yaw_rate, dt)
        path += abs(v) * dt

    ep = Episode(ended, min_clear, dse_max, math.degrees(tilt_max), k * dt, path, y)
    return rec.finish(scenario, cfg, slope_signed, ep, ROLLOVER_DEG)
