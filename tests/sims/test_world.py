"""The harder world: the soil law against hand calculations, ruts, steps, rough ground with the
spectrum it claims, the paper's axis names and signs, Table VI ranges, and hard-300."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sims.soil import SoilLaw
from workbench.core.config import Config, config_from_dict, paper_axes, signed_slope


def test_soil_law_by_hand() -> None:
    cfg = Config()
    law = SoilLaw.of(cfg)
    b = 1.25 - 1.0
    assert law.b == pytest.approx(b) and law.k == pytest.approx(4.7613e5)  # Table IV's p = k z
    # static sinkage of the 450 kg vehicle on two 0.25 x 0.881 m tracks: p = 10,018 Pa, z = 21.04 mm
    p = 450 * 9.80665 / (2 * b * 0.881)
    assert p == pytest.approx(10018.1, rel=1e-4)
    z = law.sinkage(p)
    assert z == pytest.approx(p / 4.7613e5) and z == pytest.approx(0.021041, rel=1e-4)
    # Bekker's compaction resistance of one rut: b k z^2 / 2 = 26.4 N, 52.7 N for the two tracks
    assert 2 * law.compaction_resistance(z) == pytest.approx(2 * 0.25 * 4.7613e5 * z * z / 2)
    assert 2 * law.compaction_resistance(z) == pytest.approx(52.70, abs=0.05)
    assert law.compaction_resistance(z, z) == 0.0  # a rut as deep as the track sinks costs nothing
    # Bekker with n != 1 and kc: p = (kc/b + kphi) z^n
    soft = SoilLaw.of(config_from_dict({"soil": {"n": 0.8, "kc": 2.0e4, "kphi": 8.0e5}}))
    assert soft.pressure(0.03) == pytest.approx((2.0e4 / 0.25 + 8.0e5) * 0.03**0.8)
    assert soft.sinkage(soft.pressure(0.03)) == pytest.approx(0.03)
    assert soft.work(0.03) == pytest.approx((2.0e4 / 0.25 + 8.0e5) * 0.03**1.8 / 1.8)
    # unloading / reloading: a line of slope p_u / (s_r z_u) reaching 0 at (1 - s_r) z_u
    zu = 0.02
    pu = law.pressure(zu)
    assert law.normal(zu, zu) == (pu, zu)
    mid = law.normal(0.5 * (1 + 0.95) * zu, zu)[0]
    assert mid == pytest.approx(0.5 * pu)  # half-way back up the reloading line
    assert law.normal(0.95 * zu, zu)[0] == pytest.approx(0.0, abs=1e-6)
    assert law.normal(0.03, zu) == (law.pressure(0.03), 0.03)  # deeper: virgin loading, plastic
    # Janosi-Hanamoto: tau = (c + sigma tan phi)(1 - exp(-j / K))
    tau = law.shear(1.0e4, 0.025)
    assert tau == pytest.approx((1040 + 1.0e4 * math.tan(math.radians(28))) * (1 - math.exp(-1)))


def _drive_world(config: Config, terrain, commands, seconds: float):  # type: ignore[no-untyped-def]
    """Step the physics world by hand: commands(t) -> (wl, wr); returns positions and the vehicle."""
    from sims._bullet import pb  # noqa: PLC0415
    from sims.physics import World, quat_to_matrix  # noqa: PLC0415
    from sims.record import PHYSICS_HZ  # noqa: PLC0415
    from sims.scenario import Scenario  # noqa: PLC0415

    sc = Scenario("rig", 1, "flat", 0.0, 0, (), goal_x_m=1e3, initial_speed_mps=0.0, timeout_s=seconds)
    world = World(sc, terrain, config)
    veh, cid, dt = world.vehicle, world.client, 1.0 / PHYSICS_HZ
    out, res = [], []
    try:
        for k in range(int(seconds * PHYSICS_HZ)):
            pos, orn = pb.getBasePositionAndOrientation(veh.body, physicsClientId=cid)
            lin, ang = pb.getBaseVelocity(veh.body, physicsClientId=cid)
            wl, wr = commands(k * dt)
            veh.step(wl, wr, dt, pos, quat_to_matrix(orn), lin, ang)
            pb.stepSimulation(physicsClientId=cid)
            out.append(pos)
            res.append(float(veh.last_resistance.sum()))
        return np.array(out), np.array(res), dict(veh.ruts)
    finally:
        world.close()


def test_a_second_pass_over_a_rut_sinks_less() -> None:
    """Forward 2 s cuts a rut (compaction resistance about Bekker's 53 N), back over it costs
    almost nothing: the rut carries the load on its reloading line. The command ramps at 1.5 m/s^2
    here: a start or a stop at the motors' full current cuts a deeper rut (the slip sinks it), and
    this test is about the soil's memory."""
    from sims.terrain import PlaneTerrain  # noqa: PLC0415

    cfg = Config()
    w = 0.9 / cfg.drive_wheel_radius_m

    def command(t: float) -> tuple[float, float]:
        # ramps of 1.5 m/s^2: forward from rest, to a stop at 3 s, back from 4 s
        speed = min(1.0, t / 0.6, (3.0 - t) / 0.6) if t < 3.0 else -min(1.0, max(0.0, t - 4.0) / 0.6)
        return w * speed, w * speed

    pos, res, ruts = _drive_world(cfg, PlaneTerrain(), command, 7.0)
    forward = res[150:240]  # driving on virgin soil
    back = res[450:600]  # reversing over the rut
    assert np.median(forward) == pytest.approx(52.7, rel=0.25)
    assert np.median(back) < 0.1 * np.median(forward)
    depths = np.array(list(ruts.values()))
    # the static sinkage (21.0 mm) and the slip's on top: 26.0 mm before the motor model, 26.6 mm with it
    assert 0.021 <= np.median(depths[depths > 0.005]) <= 0.028
    assert pos[300, 0] > 2.0 and pos[-1, 0] < pos[400, 0] - 1.5  # it really went forward and back


def test_the_track_arcs_climb_a_step_below_the_axle() -> None:
    from sims.terrain import StepTerrain  # noqa: PLC0415

    cfg = Config()
    w = 0.6 / cfg.drive_wheel_radius_m
    step = StepTerrain(x_m=2.0, height_m=0.12)
    pos, _, _ = _drive_world(cfg, step, lambda t: (w, w), 8.0)
    assert pos[-1, 0] > 4.0  # past the step
    assert pos[-1, 2] - pos[0, 2] == pytest.approx(0.12, abs=0.03)  # and up on it


def test_rough_ground_has_the_iso_8608_spectrum_it_claims() -> None:
    from sims.terrain import ISO_8608, ISO_N0, PlaneTerrain, SpectralTerrain, profile_psd  # noqa: PLC0415

    for cls in ("B", "D"):
        t = SpectralTerrain(PlaneTerrain(), cls, seed=42, bumps_per_100m2=0, stones_per_100m2=0)
        _, h = t._grid
        g, n = profile_psd(h, t.cell)
        band = (n > 0.05) & (n < 2.0)
        slope = np.polyfit(np.log(n[band]), np.log(g[band]), 1)[0]
        assert slope == pytest.approx(-2.0, abs=0.2), (cls, slope)  # ISO 8608: waviness w = 2
        near = (n > 0.5 * ISO_N0) & (n < 2 * ISO_N0)
        level = float(np.exp(np.mean(np.log(g[near] * (n[near] / ISO_N0) ** 2))))
        assert level == pytest.approx(ISO_8608[cls], rel=0.05)
        # profiles across (along y) have the same spectrum: the surface is isotropic
        gy, ny = profile_psd(h.T, t.cell)
        near_y = (ny > 0.5 * ISO_N0) & (ny < 2 * ISO_N0)
        level_y = float(np.exp(np.mean(np.log(gy[near_y] * (ny[near_y] / ISO_N0) ** 2))))
        assert level_y == pytest.approx(ISO_8608[cls], rel=0.5)
    # heights and normals agree: the normal is the gradient of the interpolated surface
    t = SpectralTerrain(PlaneTerrain("uphill", 10.0), "C", seed=1)
    _, nrm = t.height_normal(5.013, 0.31)  # inside a grid cell (the bilinear patch is smooth there)
    e = 1e-4
    gx = (t.height_normal(5.013 + e, 0.31)[0] - t.height_normal(5.013 - e, 0.31)[0]) / (2 * e)
    assert -nrm[0] / nrm[2] == pytest.approx(gx, rel=1e-3)


def test_one_axis_convention_and_the_papers_slope_signs() -> None:
    cfg = Config()
    axes = {ch: words for ch, _, words in paper_axes(cfg.stability)}
    assert axes == {
        "a_x": "lateral",
        "a_y": "forward",
        "a_z": "vertical",
        "a_rx": "yaw",
        "a_ry": "roll",
        "a_rz": "pitch",
    }
    assert (signed_slope("uphill", 9), signed_slope("downhill", 7), signed_slope("cross", 6)) == (9, -7, -6)


# Table VI (docs/spec.md section 4): the judged rows and their channels
PAPER = {
    "around the x-axis (yaw) (rad/s^2)": "a_rx",
    "around the y-axis (roll) (rad/s^2)": "a_ry",
    "around the z-axis (pitch) (rad/s^2)": "a_rz",
    "z-axis (vertical) (g)": "a_z",
    "DSE (max)": "dse_max",
}


@pytest.fixture(scope="module")
def field_peaks(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, float]]:
    from analysis.peaks import peaks  # noqa: PLC0415
    from sims.campaign import simulate  # noqa: PLC0415
    from sims.scenario import preset_scenario  # noqa: PLC0415

    cfg = Config()
    d = tmp_path_factory.mktemp("field")
    out = {}
    for name in ("field-1", "field-2", "field-3"):
        simulate(preset_scenario(name, 0, cfg), d / f"{name}.mcap", cfg, "physics")
        out[name] = peaks(d / f"{name}.mcap", cfg).values
    return out


def test_field_presets_table_vi(field_peaks: dict[str, dict[str, float]]) -> None:
    """The rough ramp (ISO class E, docs/results/table-vi-sim.md), seed 0, from a settled start,
    differentiated as the vehicle does: yaw, roll, pitch, vertical g and DSE of every preset
    within a factor of two of its own experiment's Table VI value (seed 0's draw; how many of the
    thirty-seed medians are within 25% of their own value is the results file's to say, and it is
    not all of them). Slopes carry the paper's signs."""
    slopes = [field_peaks[n]["slope angle (deg)"] for n in ("field-1", "field-2", "field-3")]
    assert slopes == [9.0, -7.0, -6.0]

    from workbench.core.config import TABLE_VI  # noqa: PLC0415

    for k, (name, vals) in enumerate(field_peaks.items()):
        for label, channel in PAPER.items():
            ratio = abs(vals[label]) / abs(TABLE_VI[channel][k])
            assert 0.5 <= ratio <= 2.0, (name, label, vals[label], TABLE_VI[channel][k])


def test_field_1_steers_for_its_obstacle_not_for_the_ramp() -> None:
    """Over a 0.5 m transition the sonars took the rising ramp for an obstacle and every field-1
    run turned away from it before its obstacle was near (docs/decisions.md item 23). Now the run
    without its obstacle never turns, and with it the first turn comes about 4 s after the start,
    for the D group's obstacle (the paper's experiment 1 steered at 4 s)."""
    from sims.campaign import run  # noqa: PLC0415
    from sims.scenario import preset_scenario  # noqa: PLC0415
    from workbench.core.config import TABLE_I  # noqa: PLC0415

    cfg = Config()
    sc = preset_scenario("field-1", 0, cfg, seed=1)
    bare = run(replace(sc, obstacles=()), cfg, "physics")
    assert "avoid" not in bare.decision_phase
    rec = run(sc, cfg, "physics")
    first = rec.decision_phase.index("avoid")
    t = (rec.decision_t[first] - rec.imu_t[0]) / 1e9
    assert 3.8 <= t <= 4.6, t
    assert TABLE_I[int(rec.decision_condition[first]) - 1].pattern[3] == 1  # group D sees it


def test_a_run_on_rough_ground_starts_at_rest_on_the_soil() -> None:
    """Seed 1 of field-1 placed its start pose 25 mm above where the soil carries it: the run began
    with the chassis dropping (roll acceleration 24 rad/s^2 in its first 0.1 s, judged an
    instability). The parked vehicle now settles first, and the run starts from rest."""
    from scipy.signal import savgol_filter  # noqa: PLC0415

    from sims._bullet import pb  # noqa: PLC0415
    from sims.campaign import run  # noqa: PLC0415
    from sims.physics import World  # noqa: PLC0415
    from sims.scenario import preset_scenario, terrain_for  # noqa: PLC0415

    cfg = Config()
    sc = preset_scenario("field-1", 0, cfg, seed=1)
    world = World(sc, terrain_for(sc), cfg)
    try:
        lin, ang = pb.getBaseVelocity(world.vehicle.body, physicsClientId=world.client)
    finally:
        world.close()
    assert math.hypot(*lin) < 0.005 and math.hypot(*ang) < 0.005
    rec = run(sc, cfg, "physics")
    alpha = savgol_filter(rec.imu_gyro, 9, 2, deriv=1, delta=0.01, axis=0)
    first = (rec.imu_t - rec.imu_t[0]) < 500_000_000
    assert np.abs(alpha[first]).max() < 8.0  # 24.4 rad/s^2 (roll) before the vehicle settled
    assert rec.outcome == "success"


def test_hard_300_is_hard_and_held_out() -> None:
    from sims.geometry import Circle  # noqa: PLC0415
    from sims.scenario import HARD_SEED_BASE, preset_scenario, preset_size  # noqa: PLC0415

    cfg = Config()
    assert preset_size("hard-300") == 300
    scs = [preset_scenario("hard-300", i, cfg) for i in range(0, 300, 7)]
    assert all(2 <= len(s.obstacles) <= 3 for s in scs)
    assert all(0 <= s.slope_deg <= 15 and s.roughness in ("B", "C", "D") for s in scs)
    assert all(s.goal_tolerance_m == 0.5 and s.seed >= HARD_SEED_BASE for s in scs)
    kinds = {getattr(o, "kind", "") for s in scs for o in s.obstacles}
    assert {"box", "rock", "tree"} <= kinds and any(isinstance(o, Circle) for s in scs for o in s.obstacles)
    # the same index gives the same scene
    assert preset_scenario("hard-300", 5, cfg) == preset_scenario("hard-300", 5, cfg)


def test_a_user_picks_the_roughness_of_an_encounter_or_a_field_preset() -> None:
    from sims.scenario import FIELD_ROUGHNESS, preset_scenario, requested, terrain_for  # noqa: PLC0415
    from sims.terrain import SpectralTerrain  # noqa: PLC0415

    cfg = Config()
    # the field preset's own class is the preset itself (same scene, same run id)
    assert requested(cfg, preset="field-1", seed=2, roughness=FIELD_ROUGHNESS) == preset_scenario(
        "field-1", 0, cfg, seed=2
    )
    other = requested(cfg, preset="field-1", seed=2, roughness="D")
    assert other.roughness == "D" and other.name == "field-1-D-s2" and other.ground == "ramp"
    t = terrain_for(other)
    assert isinstance(t, SpectralTerrain) and t.roughness == "D"
    enc = requested(cfg, condition=4, slope_kind="uphill", slope_deg=12.0, seed=1, roughness="C")
    smooth = requested(cfg, condition=4, slope_kind="uphill", slope_deg=12.0, seed=1)
    assert enc.roughness == "C" and smooth.roughness == "" and enc.name != smooth.name
    assert enc.obstacles == smooth.obstacles  # the class changes the ground, not the scene


def test_a_goal_region_fails_a_run_that_ends_off_the_course_line(tmp_path: Path) -> None:
    from sims.campaign import run  # noqa: PLC0415
    from sims.scenario import encounter  # noqa: PLC0415

    cfg = Config()
    sc = encounter(4, "flat", 0.0, seed=2, config=cfg)  # the expert passes the obstacle, then holds its heading
    free = run(sc, cfg, "kinematic")
    assert free.outcome == "success" and abs(free.metrics["lateral_m"]) > 0.5
    strict = run(replace(sc, goal_tolerance_m=0.5), cfg, "kinematic")
    assert strict.outcome == "off_course"
