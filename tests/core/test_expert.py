"""The expert controller: Table I exactly, a rule for the 17 other patterns, Algorithm I's phases."""

from __future__ import annotations

import math

import pytest

from workbench.core.config import TABLE_I, Config, G, config_from_dict
from workbench.core.controller import Observation
from workbench.core.expert import DECISIONS, ROW_BY_CONDITION, ExpertController, classify, covering_mask

INF = math.inf


def ranges_for(pattern: tuple[int, ...], near: float = 1.2) -> list[float]:
    return [near if bit else INF for bit in pattern]


@pytest.mark.parametrize("row", TABLE_I, ids=lambda r: f"c{r.condition}")
def test_table_i_patterns_give_their_rows(row) -> None:  # type: ignore[no-untyped-def]
    c = classify(ranges_for(row.pattern))
    assert c.condition == row.condition and not c.covered
    assert (c.row.theta_m_deg, c.row.omega_l, c.row.omega_r, c.row.omega_o) == (
        row.theta_m_deg,
        row.omega_l,
        row.omega_r,
        row.omega_o,
    )


def test_all_32_patterns_map_to_a_decision() -> None:
    assert len(DECISIONS) == 32
    assert DECISIONS[0] is None
    assert all(DECISIONS[m] is not None for m in range(1, 32))
    unlisted = [m for m in range(32) if m == 0 or m not in {r.mask for r in TABLE_I}]
    assert len(unlisted) == 17


@pytest.mark.parametrize(
    ("pattern", "condition"),
    [
        ((1, 0, 1, 0, 0), 10),  # A and C: the span A..C
        ((0, 1, 0, 1, 0), 11),  # B and D: B..D
        ((1, 0, 0, 0, 1), 15),  # A and E: the whole front
        ((0, 0, 1, 0, 1), 12),  # C and E: C..E
        ((1, 1, 0, 1, 0), 13),  # A, B, D: A..D
        ((0, 1, 0, 0, 1), 14),  # B and E: B..E
    ],
)
def test_non_contiguous_patterns_take_their_covering_span(pattern: tuple[int, ...], condition: int) -> None:
    c = classify(ranges_for(pattern))
    assert c.condition == condition and c.covered


def test_covering_mask_is_the_span() -> None:
    assert covering_mask(0b10001) == 0b11111
    assert covering_mask(0b00100) == 0b00100
    assert covering_mask(0) == 0


def test_trigger_distance_is_inclusive_and_inf_or_nan_never_detects() -> None:
    assert classify([1.5, INF, INF, INF, INF]).condition == 1
    assert classify([1.5001, INF, INF, INF, INF]).condition == 0
    assert classify([math.nan, INF, INF, INF, INF]).condition == 0
    with pytest.raises(ValueError):
        classify([1.0, 2.0])


def _drive(
    ctl: ExpertController, steps: list[tuple[list[float], float]], dse: float = 0.0
) -> list[tuple[str, float, float]]:
    out = []
    for i, (ranges, heading) in enumerate(steps):
        obs = Observation(t_ns=i * 50_000_000, ranges=tuple(ranges), yaw=heading, wheel_speeds=(5.5, 5.5), dse=dse)  # type: ignore[arg-type]
        cmd = ctl.step(obs)
        assert cmd.decision is not None
        out.append((cmd.decision.phase, cmd.omega_l, cmd.omega_r))
    return out


def test_algorithm_i_phases_and_table_speeds() -> None:
    cfg = Config()
    ctl = ExpertController(cfg)
    ctl.reset(0.0)
    clear = [INF] * 5
    c3 = ranges_for((0, 0, 1, 0, 0), near=1.4)
    steps = [(clear, 0.0), (c3, 0.0), (c3, math.radians(-10))]
    # Turn past theta_m (-28 deg) and the Eq. 4 margin, then pass, then return to the course.
    steps += [(clear, math.radians(-a)) for a in (20, 30, 40, 46, 47)]
    steps += [(clear, math.radians(-47))] * 12  # 12 steps at 0.9 m/s: 0.54 m more
    out = _drive(ctl, steps)
    phases = [p for p, _, _ in out]
    assert phases[0] == "cruise" and phases[1] == "avoid"
    row = ROW_BY_CONDITION[3]
    assert out[1][1:] == (row.omega_l, row.omega_r)  # Table I speeds, exactly
    assert "pass" in phases
    # Pass distance 2.5 m at 0.9 m/s takes 2.8 s (56 steps): not yet over.
    assert phases[-1] == "pass"
    steps2 = [(clear, math.radians(-47))] * 60 + [(clear, math.radians(-20)), (clear, math.radians(-0.5))]
    out2 = _drive(ctl, steps2)
    phases2 = [p for p, _, _ in out2]
    assert "return" in phases2 and phases2[-1] == "cruise"
    ret = out2[phases2.index("return")]
    assert ret[1:] == (row.omega_r, row.omega_l)  # the return turn mirrors the avoidance turn


def test_close_obstacles_turn_on_the_spot() -> None:
    ctl = ExpertController(Config())
    out = _drive(ctl, [([INF, INF, 0.5, INF, INF], 0.0)])
    _, wl, wr = out[0]
    assert wl == pytest.approx(-wr) and wl > 0  # right turn, no forward speed
    assert wl - wr == pytest.approx(6.8 - 2.4)


def test_stability_judgment_derates_speed() -> None:
    cfg = Config()
    calm = _drive(ExpertController(cfg), [([INF] * 5, 0.0)], dse=1.0)[0]
    hot = _drive(ExpertController(cfg), [([INF] * 5, 0.0)], dse=0.9 * cfg.stability.dse_critical)[0]
    assert calm[1] == pytest.approx(cfg.expert.omega_s)
    assert hot[1] == pytest.approx(cfg.expert.omega_s * cfg.expert.derate_factor)


def test_the_expert_plans_its_stops_with_the_lesser_of_drive_and_friction() -> None:
    """Table III's drive (T / m = 10.9 m/s^2) could stop faster than the soil holds a 20 deg
    downhill: the expert plans with Coulomb's g (tan 28 deg cos 20 deg - sin 20 deg); a slower
    drive (the 1.5 m/s^2 of the results before 2026-12-21) is its own limit."""
    cfg = Config()
    assert cfg.vehicle.belt_accel_mps2 == pytest.approx(500 * G / 450)
    friction = G * (math.tan(math.radians(28)) * math.cos(math.radians(20)) - math.sin(math.radians(20)))
    assert ExpertController(cfg).deceleration == pytest.approx(friction) and friction == pytest.approx(1.546, abs=1e-3)
    slow = config_from_dict({"vehicle": {"max_accel_mps2": 1.5}})
    assert ExpertController(slow).deceleration == 1.5
