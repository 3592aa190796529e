"""DSE over polars frames: Eq. (5) as expressions, both slope-factor modes, one flag per Table II limit."""

from __future__ import annotations

import numpy as np
import polars as pl

from workbench.core.config import DSE_CHANNELS, Config, G
from workbench.core.stability import angular_acceleration

ACCEL = {"x": "linear_acceleration.x", "y": "linear_acceleration.y", "z": "linear_acceleration.z"}
GYRO = {"x": "angular_velocity.x", "y": "angular_velocity.y", "z": "angular_velocity.z"}


def with_angular_acceleration(imu: pl.DataFrame, half_window: int = 2) -> pl.DataFrame:
    """Add ``alpha_x/y/z`` (rad/s^2): local least-squares derivative of the gyro on its own times."""
    t = imu["log_time"].to_numpy()
    gyro = np.column_stack([imu[GYRO[a]].to_numpy() for a in "xyz"])
    alpha = angular_acceleration(t, gyro, half_window)
    return imu.with_columns(
        pl.Series("alpha_x", alpha[:, 0]), pl.Series("alpha_y", alpha[:, 1]), pl.Series("alpha_z", alpha[:, 2])
    )


def channel_exprs(config: Config) -> list[pl.Expr]:
    """The six signed DSE channels in the paper's order and units, named a_x .. a_rz."""
    out = []
    for name, src in zip(DSE_CHANNELS, config.stability.channel_map, strict=True):
        kind, axis = src.split("_")
        expr = pl.col(ACCEL[axis]) / G if kind == "accel" else pl.col(f"alpha_{axis}")
        out.append(expr.alias(name))
    return out


def dse(imu: pl.DataFrame, config: Config, slope_deg: float | pl.Expr = 0.0) -> pl.DataFrame:
    """Per-sample DSE of an /imu frame (``log_time`` and the Imu fields).

    Columns: log_time, the six channels, ``dse_off`` (no slope factor), ``dse_literal``
    (times |beta| / beta_max), ``dse`` (the configured mode), ``exceeded`` and ``over_<limit>``.
    """
    st = config.stability
    if "alpha_x" not in imu.columns:
        imu = with_angular_acceleration(imu)
    slope = slope_deg if isinstance(slope_deg, pl.Expr) else pl.lit(float(slope_deg))
    base = imu.select(pl.col("log_time"), *channel_exprs(config), slope.alias("slope_deg"))
    weighted = pl.sum_horizontal([pl.col(n).abs() * w for n, w in zip(DSE_CHANNELS, st.weights, strict=True)])
    literal = weighted * (pl.col("slope_deg").abs() / config.vehicle.max_climb_deg)
    out = base.with_columns(dse_off=weighted, dse_literal=literal)
    out = out.with_columns(dse=pl.col("dse_literal") if st.slope_factor == "literal" else pl.col("dse_off"))
    flags = [(pl.col(n).abs() > lim).alias(f"over_{n}") for n, lim in zip(DSE_CHANNELS, st.limits, strict=True)]
    return out.with_columns(
        *flags,
        exceeded=pl.col("dse") > st.dse_critical,
        over_beta=pl.col("slope_deg").abs() > st.beta_max_deg,
    )
