"""The kinematic run backend: a controller drives the Eq. (1) model through a scripted encounter.

No forces and no slip: the chassis follows the drive-wheel speeds exactly (within the actuator's
speed and acceleration limits) on a plane tilted as the scenario says. Sensors are modelled
geometrically with seeded noise: sonar cones ray-cast in the plane, an IMU that measures the
specific force (gravity included) and the yaw rate, drive-wheel speed sensors. It is the fast
backend for tests and the demo; the physics backend (pybullet) replaces it for credible data.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from ingest.simrun import SimRecord
from sims.geometry import clearance, euler_zyx, footprint, quat_from_matrix, ray_distance
from sims.scenario import Scenario
from workbench.core import stability
from workbench.core.config import Config, G
from workbench.core.controller import Controller, Observation
from workbench.core.expert import ExpertController
from workbench.core.kinematics import forward

SIM_EPOCH_NS = 1_700_000_000 * 1_000_000_000  # log times of simulated runs start here
PHYSICS_HZ = 100
RAYS_PER_CONE = 5
ROLLOVER_DEG = 45.0


@dataclass(frozen=True)
class Outcome:
    outcome: str  # success | collision | clearance | rollover | instability | timeout
    min_clearance_m: float
    dse_max: float
    time_s: float
    path_length_m: float

    def metrics(self) -> dict[str, float]:
        return {
            "min_clearance_m": round(self.min_clearance_m, 6),
            "dse_max": round(self.dse_max, 6),
            "time_s": round(self.time_s, 6),
            "path_length_m": round(self.path_length_m, 6),
        }


def _every(rate_hz: float) -> int:
    return max(1, round(PHYSICS_HZ / rate_hz))


def run_kinematic(scenario: Scenario, config: Config | None = None, controller: Controller | None = None) -> SimRecord:
    """Run one closed-loop episode and return its record (nothing is written here)."""
    cfg = config or Config()
    ctl = controller or ExpertController(cfg)
    frame = scenario.frame
    rng = np.random.default_rng([scenario.seed, scenario.condition, 7])
    dt = 1.0 / PHYSICS_HZ
    dt_ns = 1_000_000_000 // PHYSICS_HZ
    r = cfg.drive_wheel_radius_m
    width = cfg.vehicle.kinematic_track_width_m
    w_max = cfg.vehicle.v_max_mps / r
    dw_max = cfg.vehicle.max_accel_mps2 / r * dt
    groups = cfg.sensors.sonar.groups()
    imu = cfg.sensors.imu
    obstacles = list(scenario.obstacles)
    length, body_w = cfg.vehicle.chassis_length_m, cfg.vehicle.body_width_m

    # Start: must not overlap an obstacle.
    start_clear = min((clearance(footprint(0.0, 0.0, 0.0, length, body_w), o) for o in obstacles), default=math.inf)
    if start_clear <= 0:
        from workbench.core.errors import ScenarioError  # noqa: PLC0415

        raise ScenarioError(f"scenario {scenario.name}: an obstacle overlaps the start pose; move it")

    x = y = theta = 0.0
    w0 = scenario.initial_speed_mps / r
    wl = wr = w0
    cmd = (w0, w0)
    ctl.reset(0.0)

    every_imu = _every(imu.rate_hz)
    every_sonar = [_every(g.rate_hz) for g in groups]
    every_wheel = _every(cfg.sensors.wheel_rate_hz)
    every_odom = _every(cfg.sensors.odom_rate_hz)
    every_ctl = _every(cfg.expert.control_rate_hz)
    cone = [np.radians(np.linspace(-0.5 * g.beam_width_deg, 0.5 * g.beam_width_deg, RAYS_PER_CONE)) for g in groups]

    imu_t, imu_q, imu_w, imu_a = [], [], [], []
    son_t: list[list[int]] = [[] for _ in groups]
    son_r: list[list[float]] = [[] for _ in groups]
    wh_t, wh_s, cmd_t, cmd_s = [], [], [], []
    od_t, od_p, od_q, od_lin, od_ang = [], [], [], [], []
    de_t, de_c, de_m, de_th, de_tg, de_sc, de_ph, de_rg = [], [], [], [], [], [], [], []
    latest = [math.inf] * 5
    gyro_hist: deque[tuple[int, float]] = deque(maxlen=5)
    last_dse = 0.0
    dse_max = 0.0
    tilt_max = 0.0
    min_clear = math.inf
    path = 0.0
    outcome = "timeout"
    v_prev = scenario.initial_speed_mps
    slope_signed = frame.signed_slope_deg
    n_steps = int(scenario.timeout_s * PHYSICS_HZ)
    crit = cfg.stability.dse_critical
    k = 0
    for k in range(n_steps + 1):
        t_ns = SIM_EPOCH_NS + k * dt_ns
        rot = frame.rotation(theta)
        v, yaw_rate = forward(wl, wr, r, width)

        if k % every_imu == 0:
            accel_world = (v - v_prev) / dt * rot[:, 0] + v * yaw_rate * rot[:, 1]
            f_body = rot.T @ (accel_world + np.array([0.0, 0.0, G]))
            noise_a = rng.normal(0.0, imu.accel_noise_std, 3) + imu.accel_bias
            noise_w = rng.normal(0.0, imu.gyro_noise_std, 3) + imu.gyro_bias
            gyro = np.array([0.0, 0.0, yaw_rate]) + noise_w
            imu_t.append(t_ns)
            imu_q.append(quat_from_matrix(rot))
            imu_w.append(gyro)
            imu_a.append(f_body + noise_a)
            gyro_hist.append((t_ns, float(gyro[2])))
            roll_i, pitch_i, _ = euler_zyx(rot)
            tilt_max = max(tilt_max, abs(roll_i), abs(pitch_i))
            # Online angular acceleration (causal least-squares slope) for the stability judgment.
            alpha_z = stability.slope_of([(h[0] - t_ns) / 1e9 for h in gyro_hist], [h[1] for h in gyro_hist])
            fb = (float(f_body[0]), float(f_body[1]), float(f_body[2]))
            last_dse = stability.dse_sample(fb, (0.0, 0.0, alpha_z), slope_signed, cfg.stability, cfg.vehicle)
            dse_max = max(dse_max, last_dse)

        for g, grp in enumerate(groups):
            if k % every_sonar[g]:
                continue
            c, s = math.cos(theta), math.sin(theta)
            ox, oy = x + c * grp.x_m - s * grp.y_m, y + s * grp.x_m + c * grp.y_m
            base = theta + math.radians(grp.yaw_deg)
            best = min(ray_distance(ox, oy, math.cos(base + a), math.sin(base + a), obstacles) for a in cone[g])
            if best > grp.max_range_m or rng.random() < grp.dropout_prob:
                best = math.inf
            else:
                best = max(grp.min_range_m, best + float(rng.normal(0.0, grp.noise_std_m)))
            latest[g] = best
            son_t[g].append(t_ns)
            son_r[g].append(best)

        if k % every_ctl == 0:
            roll, pitch, _ = euler_zyx(rot)
            obs = Observation(
                t_ns=t_ns,
                ranges=(latest[0], latest[1], latest[2], latest[3], latest[4]),
                roll=roll,
                pitch=pitch,
                yaw=theta,
                slope_deg=slope_signed,
                accel=tuple(imu_a[-1]) if imu_a else (0.0, 0.0, G),
                gyro=tuple(imu_w[-1]) if imu_w else (0.0, 0.0, 0.0),
                wheel_speeds=(wl, wr),
                dse=last_dse,
            )
            out = ctl.step(obs)
            cmd = (out.omega_l, out.omega_r)
            cmd_t.append(t_ns)
            cmd_s.append(cmd)
            d = out.decision
            de_t.append(t_ns)
            de_c.append(d.condition if d else 0)
            de_m.append(d.group_mask if d else 0)
            de_th.append(d.theta_m_deg if d else 0.0)
            de_tg.append(d.heading_target_deg if d else 0.0)
            de_sc.append(d.speed_scale if d else 1.0)
            de_ph.append(d.phase if d else "learned")
            de_rg.append(obs.ranges)

        if k % every_wheel == 0:
            wh_t.append(t_ns)
            wh_s.append((wl, wr))
        if k % every_odom == 0:
            od_t.append(t_ns)
            od_p.append(frame.world(x, y))
            od_q.append(quat_from_matrix(rot))
            od_lin.append((v, 0.0, 0.0))
            od_ang.append((0.0, 0.0, yaw_rate))
            poly = footprint(x, y, theta, length, body_w)
            cl = min((clearance(poly, o) for o in obstacles), default=math.inf)
            min_clear = min(min_clear, cl)
            if cl <= 0:
                outcome = "collision"
                break
        if x >= scenario.goal_x_m:
            outcome = "success"
            break

        # Actuators: speed and acceleration limits, then the exact arc of Eq. (1).
        wl += max(-dw_max, min(dw_max, max(-w_max, min(w_max, cmd[0])) - wl))
        wr += max(-dw_max, min(dw_max, max(-w_max, min(w_max, cmd[1])) - wr))
        v_prev = v
        v, yaw_rate = forward(wl, wr, r, width)
        if abs(yaw_rate) < 1e-9:
            x, y = x + v * math.cos(theta) * dt, y + v * math.sin(theta) * dt
        else:
            th1 = theta + yaw_rate * dt
            rad = v / yaw_rate
            x, y = x + rad * (math.sin(th1) - math.sin(theta)), y - rad * (math.cos(th1) - math.cos(theta))
            theta = th1
        path += abs(v) * dt

    # The logged /stability uses the centred derivative over the whole run.
    t_arr = np.array(imu_t, dtype=np.int64)
    gyro_arr = np.array(imu_w).reshape(-1, 3)
    accel_arr = np.array(imu_a).reshape(-1, 3)
    alpha = stability.angular_acceleration(t_arr, gyro_arr)
    j = stability.judge(accel_arr, alpha, slope_signed, cfg.stability, cfg.vehicle)
    dse_log_max = float(j.dse.max()) if j.dse.size else 0.0
    if outcome == "success" and min_clear < cfg.expert.safety_margin_m:
        outcome = "clearance"
    if outcome == "success" and dse_log_max > crit:
        outcome = "instability"
    if math.degrees(tilt_max) > ROLLOVER_DEG:
        outcome = "rollover"
    res = Outcome(outcome, min_clear, max(dse_log_max, dse_max), k * dt, path)

    def arr(a: list, shape: tuple[int, ...]) -> np.ndarray:
        return np.array(a, dtype=np.float64).reshape(-1, *shape)

    return SimRecord(
        run_id="",
        scenario=scenario.to_dict(),
        outcome=res.outcome,
        metrics=res.metrics(),
        imu_t=t_arr,
        imu_quat=arr(imu_q, (4,)),
        imu_gyro=gyro_arr,
        imu_accel=accel_arr,
        sonar_t=[np.array(t, dtype=np.int64) for t in son_t],
        sonar_range=[np.array(v, dtype=np.float64) for v in son_r],
        wheel_t=np.array(wh_t, dtype=np.int64),
        wheel_speed=arr(wh_s, (2,)),
        cmd_t=np.array(cmd_t, dtype=np.int64),
        cmd_speed=arr(cmd_s, (2,)),
        odom_t=np.array(od_t, dtype=np.int64),
        odom_pos=arr(od_p, (3,)),
        odom_quat=arr(od_q, (4,)),
        odom_lin=arr(od_lin, (3,)),
        odom_ang=arr(od_ang, (3,)),
        decision_t=np.array(de_t, dtype=np.int64),
        decision_condition=np.array(de_c, dtype=np.uint8),
        decision_mask=np.array(de_m, dtype=np.uint8),
        decision_theta=np.array(de_th),
        decision_target=np.array(de_tg),
        decision_scale=np.array(de_sc),
        decision_phase=de_ph,
        decision_ranges=arr(de_rg, (5,)),
        stab_t=t_arr,
        stab_dse=j.dse,
        stab_terms=j.terms,
        stab_slope=np.full(t_arr.size, slope_signed),
        stab_factor=j.factor,
        stab_exceeded=j.exceeded,
        stab_over=j.over,
        sonar_fov=[math.radians(g.beam_width_deg) for g in groups],
        sonar_limits=[(g.min_range_m, g.max_range_m) for g in groups],
    )
