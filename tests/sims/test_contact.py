"""The compiled soil contact (sims/contact.py): it reads its parameters in the order it is given
them, its compiled floats are those of its Python source, and its rut map behaves as a dict;
the episode's shortcuts around far obstacles and rays that cannot hit change nothing."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sims.contact import PARAMS, RutMap, _rut_get, _rut_set, soil_step
from workbench.core.config import Config


def test_the_kernel_unpacks_its_parameters_in_the_order_of_params() -> None:
    code = soil_step.py_func.__code__
    assert code.co_varnames[code.co_argcount : code.co_argcount + len(PARAMS)] == PARAMS


def _state_after(terrain, seconds: float):  # type: ignore[no-untyped-def]
    """A vehicle driven in a curve for ``seconds``: its world, and the inputs of its next step."""
    from sims._bullet import pb  # noqa: PLC0415
    from sims.physics import World, quat_to_matrix  # noqa: PLC0415
    from sims.record import PHYSICS_HZ  # noqa: PLC0415
    from sims.scenario import Scenario  # noqa: PLC0415

    cfg = Config()
    sc = Scenario("rig", 1, "flat", 0.0, 0, (), goal_x_m=1e3, initial_speed_mps=0.0, timeout_s=seconds)
    world = World(sc, terrain, cfg)
    veh, cid, dt = world.vehicle, world.client, 1.0 / PHYSICS_HZ
    wl, wr = 0.9 / cfg.drive_wheel_radius_m, 0.5 / cfg.drive_wheel_radius_m
    for _ in range(int(seconds * PHYSICS_HZ)):
        pos, orn = pb.getBasePositionAndOrientation(veh.body, physicsClientId=cid)
        lin, ang = pb.getBaseVelocity(veh.body, physicsClientId=cid)
        veh.step(wl, wr, dt, pos, quat_to_matrix(orn), lin, ang)
        pb.stepSimulation(physicsClientId=cid)
    pos, orn = pb.getBasePositionAndOrientation(veh.body, physicsClientId=cid)
    lin, ang = pb.getBaseVelocity(veh.body, physicsClientId=cid)
    return world, (wl, wr, dt, pos, quat_to_matrix(orn), lin, ang)


@pytest.mark.parametrize("ground", ["plane", "rough"])
def test_the_compiled_kernel_gives_the_floats_of_its_python_source(ground: str) -> None:
    """Bit for bit: numba compiles the arithmetic without fast-math, so a run's record does not
    depend on whether the kernel was compiled (NUMBA_DISABLE_JIT=1 runs the Python)."""
    from sims.contact import contact_points  # noqa: PLC0415
    from sims.physics import HALF_HEIGHT  # noqa: PLC0415
    from sims.terrain import PlaneTerrain, SpectralTerrain  # noqa: PLC0415

    terrain = PlaneTerrain("cross", 8.0) if ground == "plane" else SpectralTerrain(PlaneTerrain("uphill", 9.0), "E", 0)
    world, (wl, wr, dt, pos, rot, lin, ang) = _state_after(terrain, 3.0)
    try:
        veh = world.vehicle
        if veh.planar:
            ground_arr = np.zeros((2, 0, 4))
        else:
            pts = contact_points(veh.half_gauge, HALF_HEIGHT, pos, rot, veh.xs, veh.arcs).tolist()
            ground_arr = np.array([[(h, *n) for h, n in (terrain.height_normal(x, y) for x, y in tr)] for tr in pts])
        assert veh.rut_map.count > 50 and np.count_nonzero(veh.tracks[:, 4:]) > 10  # a real state
        results = []
        for fn in (soil_step, soil_step.py_func):
            tracks, table = veh.tracks.copy(), veh.rut_map.table.copy()
            out = fn(veh.params, wl, wr, dt, pos, rot, lin, ang, tracks, veh.xs, veh.arcs, table, ground_arr)
            results.append((tuple(float(v) for v in out), tracks, table))
        (out_c, tracks_c, table_c), (out_p, tracks_p, table_p) = results
        assert out_c == out_p
        assert np.array_equal(tracks_c, tracks_p)
        assert np.array_equal(table_c, table_p, equal_nan=True)
        assert abs(out_c[2]) > 1000.0  # the soil carries the vehicle
    finally:
        world.close()


def test_the_rut_map_is_a_dict() -> None:
    """Against a dict, with keys of the kernel's form (ix * 1e6 + iy) along a path and across
    it, through several growths of the table."""
    rng = np.random.default_rng(5)
    ref: dict[float, float] = {}
    ruts = RutMap(per_step=16, capacity=64)
    ix, iy = 0, 0
    for _ in range(3000):
        ix += int(rng.integers(-1, 3))
        iy += int(rng.integers(-1, 2))
        added = 0
        for dx in range(-2, 3):
            key = (ix + dx) * 1e6 + (iy - 7 * dx)
            assert _rut_get(ruts.table, key) == ref.get(key, 0.0)
            depth = float(rng.random())
            added += _rut_set(ruts.table, key, depth)
            ref[key] = depth
        ruts.grew(added)
        assert ruts.count == len(ref)
    assert len(ruts.table) > 64 and ruts.as_dict() == ref
    assert _rut_get(ruts.table, -5e9 + 3.0) == 0.0


@pytest.mark.parametrize("scene", ["hard-300", "plane"])
def test_the_shortcuts_skip_only_queries_that_find_nothing(scene: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Clearance is measured only where an obstacle's bounding sphere comes within the margin of
    the vehicle's, and on a plane a sonar ray is cast only where it may reach the ground or an
    obstacle's sphere; with both shortcuts off (an infinite slack) every query is made, and the
    record is the same."""
    from sims import physics  # noqa: PLC0415
    from sims.campaign import run  # noqa: PLC0415
    from sims.scenario import encounter, preset_scenario  # noqa: PLC0415

    cfg = Config()
    sc = (
        preset_scenario("hard-300", 4, cfg) if scene == "hard-300" else encounter(4, "uphill", 12.0, seed=1, config=cfg)
    )
    calls = {"closest": 0, "found": 0, "rays": 0, "echoes": 0}
    closest, rays = physics.pb.getClosestPoints, physics.pb.rayTestBatch

    def counted_closest(*a, **k):  # type: ignore[no-untyped-def]
        pts = closest(*a, **k)
        calls["closest"] += 1
        calls["found"] += bool(pts)
        return pts

    def counted_rays(froms, tos, **k):  # type: ignore[no-untyped-def]
        hits = rays(froms, tos, **k)
        calls["rays"] += len(froms)
        calls["echoes"] += sum(h[0] >= 0 for h in hits)
        return hits

    monkeypatch.setattr(physics.pb, "getClosestPoints", counted_closest)
    monkeypatch.setattr(physics.pb, "rayTestBatch", counted_rays)
    records = []
    for slack in (physics.SPHERE_SLACK, math.inf):
        monkeypatch.setattr(physics, "SPHERE_SLACK", slack)
        calls.update(closest=0, found=0, rays=0, echoes=0)
        rec = run(sc, cfg, "physics")
        records.append((rec.outcome, rec.metrics, rec.odom_pos.tobytes(), [r.tobytes() for r in rec.sonar_range]))
        records.append(dict(calls))
    assert records[0] == records[2]
    short, full = records[1], records[3]
    assert short["found"] == full["found"] > 0 and short["closest"] < full["closest"]
    assert short["echoes"] == full["echoes"] > 0  # every ray that finds something is still cast
    assert (short["rays"] < 0.5 * full["rays"]) if scene == "plane" else (short["rays"] == full["rays"])
