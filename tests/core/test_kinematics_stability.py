"""Eq. (1)-(4) and Eq. (5): the formulas, the paper's own arithmetic, and the polars version."""

from __future__ import annotations

import math

import numpy as np
import polars as pl
import pytest

from analysis.derived import derivative
from analysis.peaks import ROW_CHANNELS
from analysis.stability import dse as dse_frame
from workbench.core import kinematics as k
from workbench.core import stability as s
from workbench.core.config import TABLE_I, Config, G, config_from_dict
from workbench.core.config import TABLE_VI as TABLE_VI_BY_CHANNEL

W = 3.25  # D + 2b
R = 0.9 / 5.5


def test_forward_and_inverse_agree() -> None:
    for row in TABLE_I:
        v, w = k.forward(row.omega_l, row.omega_r, R, W)
        wl, wr = k.inverse(v, w, R, W)
        assert (wl, wr) == pytest.approx((row.omega_l, row.omega_r))
        assert v == pytest.approx(row.omega_o * R)
        assert math.copysign(1, w) == math.copysign(1, row.theta_m_deg)


def test_turning_radius_is_v_over_yaw_rate() -> None:
    v_l, v_r = 1.1, 0.4
    v, w = 0.5 * (v_l + v_r), (v_r - v_l) / W
    assert k.turning_radius(v_l, v_r, W) == pytest.approx(abs(v / w))
    assert k.turning_radius(1.0, 1.0, W) == math.inf


def test_eq4_steering_angle() -> None:
    assert k.steering_angle_deg(0.0, 0.2, 1.5) == pytest.approx(math.degrees(math.atan(0.2 / 1.5)))
    assert k.steering_angle_deg(0.6, 0.2, 1.5) == pytest.approx(28.07, abs=0.01)  # Table I's 28 deg


def test_arc_integration_matches_small_steps() -> None:
    x, y, th = k.integrate(0.0, 0.0, 0.3, 1.2, -0.4, 2.0)
    xs = ys = 0.0
    ths = 0.3
    for _ in range(20000):
        xs, ys, ths = xs + 1.2 * math.cos(ths) * 1e-4, ys + 1.2 * math.sin(ths) * 1e-4, ths - 0.4 * 1e-4
    assert (x, y, th) == pytest.approx((xs, ys, ths), abs=1e-4)


def test_critical_dse_is_726_from_table_ii() -> None:
    cfg = Config().stability
    assert cfg.dse_critical == pytest.approx(7.26, abs=1e-12)
    assert pytest.approx(7.26) == 0.2 * 1 + 0.2 * 0.8 + 0.1 * 2 + 0.1 * 9 + 0.2 * 13 + 0.2 * 16


# slope, around x, y, z (rad/s^2), x, y, z (g), DSE max, per experiment
TABLE_VI = {k + 1: tuple(TABLE_VI_BY_CHANNEL[ch][k] for ch in ROW_CHANNELS) for k in range(3)}


def _peaks_as_channels(row: tuple[float, ...]) -> np.ndarray:
    """Table VI peaks in the paper's channel order a_x, a_y, a_z, a_rx, a_ry, a_rz."""
    _, ax_rot, ay_rot, az_rot, x, y, z, _ = row
    return np.array([[x, y, z, ax_rot, ay_rot, az_rot]])


def test_table_vi_arithmetic_of_spec_section_4() -> None:
    cfg = Config()
    weighted = {e: float(s.dse(_peaks_as_channels(r), 0.0, cfg.stability, cfg.vehicle)[0]) for e, r in TABLE_VI.items()}
    assert weighted[1] == pytest.approx(4.05, abs=0.005)
    literal = config_from_dict({"stability": {"slope_factor": "literal"}})
    lit1 = float(s.dse(_peaks_as_channels(TABLE_VI[1]), 9.0, literal.stability, literal.vehicle)[0])
    assert lit1 == pytest.approx(1.21, abs=0.005)  # not the paper's 3.11: the literal factor cannot be right
    ratios = [round(TABLE_VI[e][-1] / weighted[e], 2) for e in (1, 2, 3)]
    assert ratios == [0.77, 0.77, 0.80]
    assert all(weighted[e] < cfg.stability.dse_critical for e in weighted)


def test_judge_flags_each_limit() -> None:
    cfg = Config()
    accel = np.array([[0.0, 0.0, G], [0.0, 1.1 * G, G], [0.9 * G, 0.0, 2.5 * G]])
    alpha = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 10.0], [14.0, 17.0, 0.0]])
    j = s.judge(accel, alpha, np.array([0.0, 5.0, 25.0]), cfg.stability, cfg.vehicle)
    assert j.over[0].tolist() == [False] * 7
    assert j.over[1].tolist() == [True, False, False, True, False, False, False]  # a_x lateral, a_rx yaw
    assert j.over[2].tolist() == [False, True, True, False, True, True, True]
    assert j.dse[0] == pytest.approx(0.1)  # 1 g vertical times 0.1
    online = s.dse_sample(tuple(accel[2]), tuple(alpha[2]), 25.0, cfg.stability, cfg.vehicle)  # type: ignore[arg-type]
    assert online == pytest.approx(j.dse[2])


def test_angular_acceleration_of_a_ramp_is_exact() -> None:
    t = np.cumsum(np.r_[0, np.full(99, 10_000_000)]).astype(np.int64) + 1_700_000_000 * 10**9
    t[50:] += 3_000_000  # uneven sampling
    ramp = 2.5 * (t - t[0]) / 1e9
    alpha = s.angular_acceleration(t, np.column_stack([ramp, -ramp, np.zeros_like(ramp)]))
    assert np.allclose(alpha[:, 0], 2.5) and np.allclose(alpha[:, 1], -2.5) and np.allclose(alpha[:, 2], 0.0)


def test_polars_dse_matches_the_array_formula() -> None:
    cfg = Config()
    rng = np.random.default_rng(2)
    n = 500
    t = np.arange(n, dtype=np.int64) * 10_000_000
    acc = rng.normal(0, 3, (n, 3))
    gyro = rng.normal(0, 0.5, (n, 3))
    frame = pl.DataFrame(
        {"log_time": t}
        | {f"linear_acceleration.{a}": acc[:, i] for i, a in enumerate("xyz")}
        | {f"angular_velocity.{a}": gyro[:, i] for i, a in enumerate("xyz")}
    )
    out = dse_frame(frame, cfg, slope_deg=12.0)
    alpha = derivative(t, gyro, cfg.analysis, centred=True)  # as the IMU frame is differentiated
    ref = s.judge(acc, alpha, 12.0, cfg.stability, cfg.vehicle)
    assert np.allclose(out["dse"].to_numpy(), ref.dse, equal_nan=True)
    assert np.allclose(out["dse_literal"].to_numpy(), ref.dse * 12.0 / 30.0, equal_nan=True)
    assert out["exceeded"].to_list() == ref.exceeded.tolist()
    assert out["over_a_rx"].to_list() == ref.over[:, 3].tolist()
