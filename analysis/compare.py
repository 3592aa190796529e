"""Virtual vs real (the paper's Fig. 13) and the kinematics fit (effective track width).

Compare: both runs are put on one 20 Hz grid from their start of motion, the lag is refined by
cross-correlating speed and heading change, and on the overlap we report the average relative
error of the centre speed in steady state (paper: 6.5%), the maximum heading error (paper:
2 deg), and per channel RMSE, MAE, peak error and lag.

Kinematics: yaw rate = (v_r - v_l) / W + b by least squares on samples that turn, with a 95%
confidence interval; W is reported next to the paper's D + 2b.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from analysis.derived import attitude, derivative
from analysis.frames import AnalysisError, topic_frame
from workbench.core.config import Config

GRID_HZ = 20.0
MOTION_MPS = 0.2  # a vehicle moves once its centre speed passes this
MAX_LAG_S = 3.0


def _speed(path: str | Path, radius: float) -> tuple[np.ndarray, np.ndarray]:
    tr = topic_frame(path, "/tracks/state")
    vel = np.stack(tr["velocity"].to_list()) if tr["velocity"].dtype != float else tr["velocity"].to_numpy()
    vel = np.asarray(vel, dtype=np.float64).reshape(tr.height, -1)
    if vel.shape[1] < 2:
        raise AnalysisError(f"{path}: /tracks/state needs left and right speeds")
    return tr["log_time"].to_numpy(), 0.5 * (vel[:, 0] + vel[:, 1]) * radius


def _has(path: str | Path, topic: str) -> bool:
    from workbench.core.logfile import LogReader  # noqa: PLC0415

    with LogReader(path) as r:
        return topic in r.topics()


def _odom_speed(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    od = topic_frame(path, "/odom")
    return od["log_time"].to_numpy(), od["twist.twist.linear.x"].to_numpy()


def _heading(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    imu = attitude(topic_frame(path, "/imu"))
    return imu["log_time"].to_numpy(), np.unwrap(imu["yaw"].to_numpy())


def _grid(t: np.ndarray, v: np.ndarray, t0: int, n: int) -> np.ndarray:
    tg = t0 + np.arange(n) * (1e9 / GRID_HZ)
    return np.interp(tg, t.astype(np.float64), v, left=np.nan, right=np.nan)


def _start(t: np.ndarray, v: np.ndarray) -> int:
    moving = np.nonzero(np.abs(v) > MOTION_MPS)[0]
    if moving.size == 0:
        raise AnalysisError("the run never moves (centre speed stays below 0.2 m/s)")
    return int(t[moving[0]])


def _lag(a: np.ndarray, b: np.ndarray) -> int:
    """Grid steps by which b lags a (maximising the correlation of the overlapping parts)."""
    best, best_k = -np.inf, 0
    m = int(MAX_LAG_S * GRID_HZ)
    for k in range(-m, m + 1):
        x, y = (a[: a.size - k], b[k:]) if k >= 0 else (a[-k:], b[: b.size + k])
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 20:
            continue
        xs, ys = x[ok] - x[ok].mean(), y[ok] - y[ok].mean()
        den = math.sqrt(float((xs * xs).sum() * (ys * ys).sum())) or 1.0
        c = float((xs * ys).sum()) / den
        if c > best:
            best, best_k = c, k
    return best_k


def compare(sim: str | Path, field: str | Path, config: Config, radius: float | None = None) -> dict[str, Any]:
    r = radius if radius is not None else config.drive_wheel_radius_m
    # The centre speed from the same source on both sides: odometry when both runs have it
    # (ground speed), else the drive-wheel speeds (which include the tracks' slip).
    if _has(sim, "/odom") and _has(field, "/odom"):
        (ts, vs), (tf, vf), source = _odom_speed(sim), _odom_speed(field), "/odom"
    else:
        (ts, vs), (tf, vf), source = _speed(sim, r), _speed(field, r), "/tracks/state"
    hs_t, hs = _heading(sim)
    hf_t, hf = _heading(field)
    s0, f0 = _start(ts, vs), _start(tf, vf)
    n = int(min((ts[-1] - s0), (tf[-1] - f0)) / 1e9 * GRID_HZ)
    if n < 40:
        raise AnalysisError(f"{sim} / {field}: less than 2 s of motion overlap to compare")
    gs, gf = _grid(ts, vs, s0, n), _grid(tf, vf, f0, n)
    hgs = np.degrees(_grid(hs_t, hs, s0, n) - np.interp(s0, hs_t.astype(float), hs))
    hgf = np.degrees(_grid(hf_t, hf, f0, n) - np.interp(f0, hf_t.astype(float), hf))
    k = _lag(np.concatenate([gs, hgs / 30.0]), np.concatenate([gf, hgf / 30.0])) if n > 80 else 0
    if k:
        gf, hgf = (np.roll(gf, -k), np.roll(hgf, -k))
        if k > 0:
            gf[-k:], hgf[-k:] = np.nan, np.nan
        else:
            gf[:-k], hgf[:-k] = np.nan, np.nan
    # Steady state: the speed changes slowly on both runs.
    tg = (np.arange(n) / GRID_HZ * 1e9).astype(np.int64)
    acc_s = np.abs(derivative(tg, np.nan_to_num(gs), config.analysis))
    acc_f = np.abs(derivative(tg, np.nan_to_num(gf), config.analysis))
    steady = np.isfinite(gs) & np.isfinite(gf) & (acc_s < 0.15) & (acc_f < 0.15) & (np.abs(gf) > MOTION_MPS)
    are = float(np.mean(np.abs(gs[steady] - gf[steady]) / np.abs(gf[steady]))) * 100 if steady.any() else float("nan")
    ok_h = np.isfinite(hgs) & np.isfinite(hgf)
    channels = {}
    for name, a, b in (("speed_mps", gs, gf), ("heading_deg", hgs, hgf)):
        ok = np.isfinite(a) & np.isfinite(b)
        e = a[ok] - b[ok]
        channels[name] = {
            "rmse": float(np.sqrt(np.mean(e * e))) if e.size else float("nan"),
            "mae": float(np.mean(np.abs(e))) if e.size else float("nan"),
            "peak_error": float(e[np.argmax(np.abs(e))]) if e.size else float("nan"),
            "lag_s": _lag(a, b) / GRID_HZ,
        }
    return {
        "sim": str(sim),
        "field": str(field),
        "start_offset_s": (f0 - s0) / 1e9,
        "sim_motion_start_ns": int(s0),
        "field_motion_start_ns": int(f0),
        "lag_s": k / GRID_HZ,
        "overlap_s": n / GRID_HZ,
        "speed_source": source,
        "alignment": f"linear interpolation onto a {GRID_HZ:g} Hz grid from each run's start of motion, then the cross-correlation lag",
        "steady_fraction": float(steady.mean()),
        "speed_are_pct": are,
        "paper_speed_are_pct": 6.5,
        "heading_max_error_deg": float(np.max(np.abs(hgs[ok_h] - hgf[ok_h]))) if ok_h.any() else float("nan"),
        "paper_heading_max_error_deg": 2.0,
        "channels": channels,
    }


def _icr_offset(path: str | Path) -> tuple[float, list[float]]:
    """Longitudinal offset of the instantaneous centre of rotation from the centre of mass,
    x_icr = -v_y / yaw_rate on turning samples of /odom (NaN without odometry)."""
    try:
        od = topic_frame(path, "/odom")
    except AnalysisError:
        return float("nan"), [float("nan"), float("nan")]
    vy = od["twist.twist.linear.y"].to_numpy()
    wz = od["twist.twist.angular.z"].to_numpy()
    turn = np.abs(wz) > 0.05
    if turn.sum() < 10:
        return float("nan"), [float("nan"), float("nan")]
    x = -vy[turn] / wz[turn]
    m, se = float(np.mean(x)), float(np.std(x, ddof=1) / math.sqrt(x.size))
    h = float(stats.t.ppf(0.975, x.size - 1)) * se
    return m, [m - h, m + h]


def kinematics_fit(path: str | Path, config: Config, radius: float | None = None) -> dict[str, Any]:
    """Fit yaw_rate = (v_r - v_l) / W + b; W with its 95% confidence interval."""
    r = radius if radius is not None else config.drive_wheel_radius_m
    tr = topic_frame(path, "/tracks/state")
    vel = np.asarray(np.stack(tr["velocity"].to_list()), dtype=np.float64).reshape(tr.height, -1)
    tt = tr["log_time"].to_numpy()
    imu = topic_frame(path, "/imu")
    ti = imu["log_time"].to_numpy()
    cov = imu["angular_velocity_covariance"].to_list()[0] if "angular_velocity_covariance" in imu.columns else [0.0]
    if cov and cov[0] == -1:  # the IMU does not measure rates: differentiate the heading
        yaw = np.unwrap(attitude(imu)["yaw"].to_numpy())
        wz = derivative(ti, yaw, config.analysis)
        rate_source = "derivative of the heading"
    else:
        wz = imu["angular_velocity.z"].to_numpy()
        rate_source = "gyro z"
    w = np.interp(tt.astype(float), ti.astype(float), np.nan_to_num(wz))
    dv = (vel[:, 1] - vel[:, 0]) * r
    ok = np.isfinite(w) & np.isfinite(dv) & (np.abs(dv) > 1e-6) & (tt >= ti[0]) & (tt <= ti[-1])
    if ok.sum() < 10:
        raise AnalysisError(f"{path}: fewer than 10 turning samples with track speeds and yaw rate")
    res = stats.linregress(dv[ok], w[ok])
    slope, se = float(res.slope), float(res.stderr)
    tcrit = float(stats.t.ppf(0.975, int(ok.sum()) - 2))
    lo, hi = slope - tcrit * se, slope + tcrit * se
    width = 1.0 / slope if slope else float("inf")
    ci = sorted([1.0 / hi if hi else float("inf"), 1.0 / lo if lo else float("inf")])
    icr = _icr_offset(path)
    return {
        "run": str(path),
        "icr_x_m": icr[0],
        "icr_x_ci95_m": icr[1],
        "samples": int(ok.sum()),
        "yaw_rate_source": rate_source,
        "wheel_radius_m": r,
        "effective_width_m": width,
        "ci95_m": ci if lo * hi > 0 else [float("nan"), float("nan")],
        "yaw_rate_offset_rad_s": float(res.intercept),
        "r2": float(res.rvalue**2),
        "paper_width_m": config.vehicle.paper_track_width_m,
        "gauge_m": config.vehicle.gauge_m,
    }
