"""The drive from components and the sensors as bought (issue 34), against hand calculations and
the data sheets."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sims.sensors import DRAWS, ImuNoise
from workbench.core.config import Config, G, config_from_dict, signed_slope
from workbench.core.controller import Observation, TrackCommand
from workbench.core.motor import Motor, drive_accel_bound
from workbench.core.stats import allan_deviation

ROOT = Path(__file__).resolve().parents[2]


def test_the_motor_against_a_hand_calculation() -> None:
    """Table III's vehicle: 48 V, no-load belt speed V_max = 2.8 m/s through i = 100 on the
    0.1636 m sprocket, so k = 48 / (2.8 / 0.16364 x 100) = 0.028052 V s/rad; the current limit
    pushes one belt with T / 2 = 2451.66 N: I = 2451.66 x 0.16364 / (0.9 x 100 x 0.028052) =
    158.90 A, a stall torque of 4.4576 N m at the motor; m_eq = (1e-4 x 100^2 + 0.13) /
    0.16364^2 + 15 = 57.20 kg."""
    m = Motor.of(Config())
    assert m.k == pytest.approx(0.028052, rel=1e-4)
    assert m.current_limit == pytest.approx(158.90, rel=1e-4)
    assert m.stall_torque_nm == pytest.approx(4.4576, rel=1e-4)
    assert m.no_load_speed_mps == pytest.approx(2.8)
    assert m.m_eq == pytest.approx(57.20, rel=1e-4)
    assert m.force_limit(0.0, 1.0) == pytest.approx(2451.66, rel=1e-5)
    assert m.force_limit(2.8, 1.0) == pytest.approx(0.0, abs=1e-9)  # no push left at no-load speed
    # the voltage binds above (48 - 158.9 x 0.08) / 0.028052 rad/s at the motor: 2.0757 m/s at the belt
    assert m.force_limit(2.5, 1.0) == pytest.approx(15.4286 * (48.0 - 0.028052 * 2.5 / 0.163636 * 100) / 0.08, rel=1e-3)
    # flat: 2 x 2451.66 / (450 + 2 x 57.20) = 8.688 m/s^2; 20 deg up: (4903.3 - 450 g sin 20) / 564.4 = 6.013
    assert m.straight_acceleration(450.0, 0.0, 0.0) == pytest.approx(8.688, rel=1e-3)
    assert m.straight_acceleration(450.0, math.radians(20.0), 0.0) == pytest.approx(
        (4903.325 - 450.0 * G * math.sin(math.radians(20.0))) / 564.4, rel=1e-3
    )
    assert drive_accel_bound(Config()) == pytest.approx(8.688, rel=1e-3)
    old = Config(motor=replace(Config().motor, model="rate-limit"))
    assert drive_accel_bound(old) == pytest.approx(500 * 9.80665 / 450)


def test_the_simulated_drive_accelerates_as_the_motor_allows() -> None:
    """From rest on flat Table IV soil, full speed commanded: the chassis never accelerates faster
    than the motors allow (8.69 m/s^2), and reaches the commanded speed."""
    from sims._bullet import pb  # noqa: PLC0415
    from sims.physics import World, quat_to_matrix  # noqa: PLC0415
    from sims.scenario import Scenario  # noqa: PLC0415
    from sims.terrain import PlaneTerrain  # noqa: PLC0415

    cfg = Config()
    world = World(Scenario("flat", 0, "flat", 0.0, 0, (), goal_x_m=50.0, initial_speed_mps=0.0), PlaneTerrain(), cfg)
    try:
        veh, cid = world.vehicle, world.client
        w = 2.0 / cfg.drive_wheel_radius_m
        speeds = []
        for _ in range(300):
            pos, orn = pb.getBasePositionAndOrientation(veh.body, physicsClientId=cid)
            lin, ang = pb.getBaseVelocity(veh.body, physicsClientId=cid)
            veh.step(w, w, 0.01, pos, quat_to_matrix(orn), lin, ang)
            pb.stepSimulation(physicsClientId=cid)
            speeds.append(math.hypot(lin[0], lin[1]))
    finally:
        world.close()
    accel = np.diff(speeds) / 0.01
    assert accel.max() <= 8.69 * 1.05 and speeds[-1] == pytest.approx(2.0, abs=0.15)


def test_imu_noise_statistics_are_the_data_sheets() -> None:
    """ADIS16470 (rev. C): the Allan deviation at 1 s is the white-noise density, and its floor
    read as flicker noise (min / 0.664) is the in-run bias stability, each within 20%; six hours
    of samples at 10 Hz."""
    imu = replace(Config().sensors.imu, rate_hz=10.0)
    noise = ImuNoise(imu)
    rng = np.random.default_rng(7)
    n = 6 * 3600 * 10
    z = rng.standard_normal((n, 6 + DRAWS))
    bias = np.array([noise.bias(z[k, 6:]) for k in range(n)])
    gyro = noise.gyro_std * z[:, 3] + bias[:, 3]
    accel = noise.accel_std * z[:, 0] + bias[:, 0]
    taus = np.logspace(1.0, 3.0, 15)
    for x, density, stability in (
        (gyro, imu.gyro_noise_density, imu.gyro_bias_instability),
        (accel, imu.accel_noise_density, imu.accel_bias_instability),
    ):
        assert allan_deviation(x, 10.0, np.array([1.0]))[0] == pytest.approx(density, rel=0.2)
        assert np.nanmin(allan_deviation(x, 10.0, taus)) / 0.664 == pytest.approx(stability, rel=0.2)


class _Hold:
    """Drives both tracks at one speed and keeps the slope each observation carried."""

    def __init__(self, omega: float) -> None:
        self.omega, self.slopes = omega, []

    def reset(self, initial_heading: float) -> None:
        pass

    def step(self, obs: Observation) -> TrackCommand:
        self.slopes.append(obs.slope_deg)
        return TrackCommand(self.omega, self.omega)


@pytest.mark.slow
@pytest.mark.parametrize("kind,deg", [("uphill", 15.0), ("downhill", 15.0), ("cross", 10.0), ("flat", 0.0)])
def test_the_drivers_slope_is_estimated_on_board(kind: str, deg: float) -> None:
    """The slope a driver sees comes from the attitude filter: on a smooth slope of firm ground
    (the paper's asphalt ramp; sample_logs/rig-ground.toml) within 1 deg of the nominal over the
    second half of 10 s, parked and driving at 0.9 m/s, with Table VI's sign (cross negative).
    On Table IV's soft soil the chassis itself sits up to 1.5 deg steeper than the ground when
    climbing (the rear sinks deeper), and the estimate says so: within 2 deg there."""
    import tomllib  # noqa: PLC0415

    from sims.episode import run_episode  # noqa: PLC0415
    from sims.physics import PhysicsBackend, World  # noqa: PLC0415
    from sims.scenario import Scenario  # noqa: PLC0415
    from sims.terrain import PlaneTerrain  # noqa: PLC0415

    firm = config_from_dict({"soil": tomllib.loads((ROOT / "sample_logs" / "rig-ground.toml").read_text())["soil"]})
    nominal = signed_slope(kind, deg)
    for cfg, tol in ((firm, 1.0), (Config(), 2.0)):
        for speed in (0.0, 0.9):
            sc = Scenario("s", 0, kind, deg, 0, (), goal_x_m=100.0, initial_speed_mps=speed, timeout_s=10.0)
            ctl = _Hold(speed / cfg.drive_wheel_radius_m)
            world = World(sc, PlaneTerrain(kind, deg), cfg)
            try:
                run_episode(PhysicsBackend(world, sc, cfg), sc, cfg, ctl)
            finally:
                world.close()
            late = np.array(ctl.slopes[len(ctl.slopes) // 2 :])
            assert np.abs(late - nominal).max() < tol, (cfg is firm, speed, late.min(), late.max())


def test_the_on_board_slope_is_one_rule_for_a_sample_and_for_a_column() -> None:
    """A control step's float form and a data set's array form give the same numbers, bit for
    bit (the episode loop takes the first, dataset export the second)."""
    from workbench.core.features import onboard_slope, signed_slope_rad  # noqa: PLC0415

    rng = np.random.default_rng(3)
    roll, pitch = rng.normal(0.0, 0.2, 500), rng.normal(0.0, 0.2, 500)
    roll[:3], pitch[:3] = (0.1, -0.1, 0.0), (0.1, 0.1, 0.0)  # ties: along wins
    column = signed_slope_rad(*onboard_slope(roll, pitch))
    one = [signed_slope_rad(*onboard_slope(float(r), float(p))) for r, p in zip(roll, pitch, strict=True)]
    assert all(isinstance(v, float) for v in one)
    assert np.array_equal(column, np.array(one))
    assert signed_slope_rad(*onboard_slope(0.0, -0.2)) == pytest.approx(0.2)  # nose up: climbing
    assert signed_slope_rad(*onboard_slope(0.3, 0.0)) == pytest.approx(-0.3)  # cross: negative
