"""Derived signals: angular acceleration and jerk by a Savitzky-Golay differentiator, honest at
gaps and ends (no derivative across a gap: each gap-free segment is differentiated on its own, a
segment shorter than the window gets NaN, and so do the samples at a segment's ends, where no
window is centred), and the slope angle from attitude."""

from __future__ import annotations

import itertools
import math

import numpy as np
import polars as pl

from workbench.core.config import AnalysisConfig
from workbench.core.stats import savgol_derivative


def segments(t_ns: np.ndarray, gap_factor: float) -> list[tuple[int, int]]:
    """[start, end) index ranges between gaps (an interval > gap_factor x the median period)."""
    if t_ns.size < 2:
        return [(0, int(t_ns.size))]
    dt = np.diff(t_ns)
    med = float(np.median(dt))
    cuts = np.nonzero(dt > gap_factor * med)[0] + 1 if med > 0 else np.zeros(0, dtype=int)
    bounds = [0, *cuts.tolist(), int(t_ns.size)]
    return list(itertools.pairwise(bounds))


def derivative(
    t_ns: np.ndarray, values: np.ndarray, cfg: AnalysisConfig, window: int | None = None, *, centred: bool = False
) -> np.ndarray:
    """d(values)/dt per column (values (n,) or (n, k)); NaN where a segment is too short. The
    window is given in samples (``window``) or, by default, in seconds: ``[analysis]
    derivative_window_s`` turned into samples per gap-free segment from its median period
    (``AnalysisConfig.window_samples``), so the same motion gets the same derivative whatever the
    logger's rate (the IMU's angular accelerations and jerk).

    ``centred``: NaN for the first and last ``window // 2`` samples of each segment, where no
    window is centred on the sample. There the filter extrapolates its polynomial to the
    window's end, which for window 5, order 2 amplifies the gyro's noise and the last jolt of a
    run several times (how often that set a run's peak: docs/decisions.md item 24). The
    vehicle's own slope never takes that value (it uses five samples, centred two samples back)."""
    v = np.asarray(values, dtype=np.float64)
    out = np.full_like(v, np.nan)
    for a, b in segments(np.asarray(t_ns, dtype=np.int64), cfg.gap_factor):
        if b - a < 2:
            continue
        dt = float(np.median(np.diff(t_ns[a:b]))) / 1e9
        win = cfg.window_samples(dt) if window is None else window
        if b - a < win:
            continue
        savgol_derivative(v[a:b], win, cfg.savgol_order, dt, out=out[a:b])
        if centred:  # no window is centred on a segment's first and last win // 2 samples
            out[a : a + win // 2] = np.nan
            out[b - win // 2 : b] = np.nan
    return out


def imu_window(t_ns: np.ndarray, cfg: AnalysisConfig) -> tuple[int, float]:
    """(samples, seconds) of the angular accelerations' window at a log's median IMU period."""
    steps = np.diff(np.asarray(t_ns, dtype=np.int64)).astype(np.float64)
    dt = float(np.median(steps)) / 1e9 if steps.size else 0.0
    n = cfg.window_samples(dt)
    return n, (n - 1) * dt


def with_derivatives(imu: pl.DataFrame, cfg: AnalysisConfig, *, jerk: bool = True) -> pl.DataFrame:
    """Add alpha_x/y/z (rad/s^2, from the gyro) and, with ``jerk``, jerk_x/y/z (m/s^3, from the
    accelerometer)."""
    t = imu["log_time"].to_numpy()
    gyro = np.column_stack([imu[f"angular_velocity.{a}"].to_numpy() for a in "xyz"])
    alpha = derivative(t, gyro, cfg, centred=True)
    del gyro
    cols = [pl.Series(f"alpha_{a}", alpha[:, i]) for i, a in enumerate("xyz")]
    del alpha
    if jerk:
        acc = np.column_stack([imu[f"linear_acceleration.{a}"].to_numpy() for a in "xyz"])
        j = derivative(t, acc, cfg, centred=True)
        cols += [pl.Series(f"jerk_{a}", j[:, i]) for i, a in enumerate("xyz")]
    return imu.with_columns(*cols)


def attitude(imu: pl.DataFrame) -> pl.DataFrame:
    """roll, pitch, yaw (rad) of base_link from the Imu orientation (ZYX, REP-103)."""
    x, y, z, w = (pl.col(f"orientation.{a}") for a in "xyzw")
    return imu.with_columns(
        roll=pl.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
        pitch=(2 * (w * y - z * x)).clip(-1.0, 1.0).arcsin(),
        yaw=pl.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
    )


def slope_from_attitude(imu: pl.DataFrame) -> float:
    """The run's slope (deg) from attitude when no terrain truth exists: climbing positive.

    The larger of the median nose-up pitch and the median roll, with its sign (Table VI signs
    climbs positive and descents negative).
    """
    frame = imu if {"roll", "pitch"} <= set(imu.columns) else attitude(imu)  # a frame with its attitude
    att = frame.select(pl.col("pitch").median(), pl.col("roll").median()).row(0)
    pitch, roll = (0.0 if v is None else float(v) for v in att)
    climb = -pitch  # REP-103: nose up is negative pitch
    return math.degrees(climb if abs(climb) >= abs(roll) else roll)
