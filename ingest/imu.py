"""IMU streams of real logs: how good a stream is, how the sensor is mounted, and its orientation
where the log has none.

- ``score``: a stream's score on its data (gravity magnitude at rest near 9.81 m/s^2, gyro and
  accelerometer not constant, rate, fewest time problems), so that the best of several IMU streams
  feeds /imu.
- ``estimate_mount``: the sensor's rotation to base_link from the at-rest phases (specific force
  points along base_link +z there) and, where the vehicle drives straight, the direction of
  motion; ``apply_mount`` rotates the vectors and the orientation.
- ``fill_orientation``: an orientation from gyro and accelerometer by imufusion's AHRS (x-io
  Fusion) where the log has none (no field, a zero quaternion, or orientation_covariance[0] = -1
  as REP-145 marks "not estimated"), so that (0, 0, 0, 0) never reaches an analysis.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from workbench.core.config import G

VEC = ("angular_velocity", "linear_acceleration")
APPLY_ABOVE_DEG = 10.0  # auto mounting applies when gravity at rest is further than this from +z


def _vec(cols: dict[str, Any], key: str, n: int) -> np.ndarray:
    return np.column_stack([np.asarray(cols.get(f"{key}.{a}", np.zeros(n)), dtype=np.float64) for a in "xyz"])


def _n(cols: dict[str, Any]) -> int:
    return int(np.asarray(cols["log_time"]).size)


def rest_mask(t: np.ndarray, gyro: np.ndarray, acc: np.ndarray) -> np.ndarray:
    """Samples where the vehicle stands still: little rotation, specific force near g and steady."""
    n = t.size
    if n < 5:
        return np.zeros(n, dtype=bool)
    wn = np.linalg.norm(gyro, axis=1)
    an = np.linalg.norm(acc, axis=1)
    win = max(3, min(n, round(0.5 / max(1e-3, float(np.median(np.diff(t))) / 1e9))))
    kernel = np.ones(win) / win
    mean = np.convolve(an, kernel, mode="same")
    var = np.convolve((an - mean) ** 2, kernel, mode="same")
    return (wn < 0.05) & (np.abs(an - G) < 0.6) & (np.sqrt(var) < 0.15)


def score(cols: dict[str, Any], time_problems: int = 0) -> dict[str, float]:
    """A score in [0, 1] of an Imu stream's columns, with its parts."""
    with np.errstate(all="ignore"):  # a damaged log may hold absurd values; they only lower the score
        return _score(cols, time_problems)


def _score(cols: dict[str, Any], time_problems: int) -> dict[str, float]:
    n = _n(cols)
    if n < 2:
        return {"score": 0.0, "gravity": 0.0, "alive": 0.0, "rate": 0.0, "time": 0.0, "g_median": 0.0}
    t = np.asarray(cols["log_time"], dtype=np.int64)
    gyro, acc = _vec(cols, "angular_velocity", n), _vec(cols, "linear_acceleration", n)
    rest = rest_mask(t, gyro, acc)
    an = np.linalg.norm(acc[rest] if rest.sum() >= 10 else acc, axis=1)
    g_med = float(np.nanmedian(an)) if an.size else 0.0
    gravity = math.exp(-(((g_med - G) / 0.7) ** 2)) if math.isfinite(g_med) else 0.0
    alive = float(np.nanstd(gyro, axis=0).max() > 1e-5) * 0.5 + float(np.nanstd(acc, axis=0).max() > 1e-4) * 0.5
    dt = np.diff(t)
    rate_hz = 1e9 / float(np.median(dt[dt > 0])) if (dt > 0).any() else 0.0
    rate = min(1.0, rate_hz / 50.0)
    bad = int((dt <= 0).sum()) + time_problems
    time = max(0.0, 1.0 - bad / n)
    total = 0.4 * gravity + 0.3 * alive + 0.15 * rate + 0.15 * time
    return {
        "score": round(total, 4),
        "gravity": round(gravity, 3),
        "alive": round(alive, 3),
        "rate": round(rate, 3),
        "time": round(time, 3),
        "g_median": round(g_med, 3),
        "rate_hz": round(rate_hz, 2),
    }


def _rot_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if np.linalg.norm(v) < 1e-12:
        if c > 0:
            return np.eye(3)
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx * (1 / (1 + c))


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_rpy(r: np.ndarray) -> tuple[float, float, float]:
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    return math.atan2(float(r[2, 1]), float(r[2, 2])), pitch, math.atan2(float(r[1, 0]), float(r[0, 0]))


def estimate_mount(cols: dict[str, Any]) -> dict[str, Any]:
    """The sensor's rotation to base_link (v_base = R v_sensor) from the log itself."""
    with np.errstate(all="ignore"):
        return _estimate_mount(cols)


def _estimate_mount(cols: dict[str, Any]) -> dict[str, Any]:
    n = _n(cols)
    t = np.asarray(cols["log_time"], dtype=np.int64)
    gyro, acc = _vec(cols, "angular_velocity", n), _vec(cols, "linear_acceleration", n)
    rest = rest_mask(t, gyro, acc)
    out: dict[str, Any] = {"rest_samples": int(rest.sum())}
    if rest.sum() < 10:
        out.update(found=False, why="no phase at rest (little rotation, specific force near g) to find gravity in")
        return out
    f = np.nanmedian(acc[rest], axis=0)
    f /= np.linalg.norm(f)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(f[2])))))
    r = _rot_between(f, np.array([0.0, 0.0, 1.0]))
    # Where the vehicle drives straight (no turn) and speeds up or slows down, the horizontal
    # specific force lies along base_link x; the first such phase is taken as starting off.
    h_all = (acc @ r.T)[:, :2]
    moving = (np.linalg.norm(h_all, axis=1) > 0.3) & (np.abs((gyro @ r.T)[:, 2]) < 0.05)
    yaw = None
    if moving.sum() >= 50:
        h = h_all[moving]
        w, v = np.linalg.eigh(h.T @ h / h.shape[0])
        if w[1] > 3 * max(w[0], 1e-9):
            axis = v[:, 1]
            first = h[: max(5, h.shape[0] // 10)] @ axis
            if first.mean() < 0:
                axis = -axis
            yaw = -math.atan2(float(axis[1]), float(axis[0]))
    if yaw is not None:
        r = rpy_matrix(0.0, 0.0, yaw) @ r
    roll, pitch, yaw_all = matrix_rpy(r)
    out.update(
        found=True,
        gravity_off_z_deg=round(tilt, 2),
        rotation_rpy_deg=[round(math.degrees(x), 2) for x in (roll, pitch, yaw_all)],
        yaw_from_motion=yaw is not None,
        matrix=r.tolist(),
    )
    return out


def apply_mount(cols: dict[str, Any], r: np.ndarray) -> None:
    """Rotate an Imu's vectors by R (v_base = R v_sensor) and its orientation (R_wb = R_ws R^T), in place."""
    n = _n(cols)
    for key in VEC:
        if any(f"{key}.{a}" in cols for a in "xyz"):
            v = _vec(cols, key, n) @ r.T
            for i, a in enumerate("xyz"):
                cols[f"{key}.{a}"] = v[:, i]
    if has_orientation(cols):
        from ingest.mapping import quat_from_matrices, quat_to_matrix  # noqa: PLC0415

        q = np.column_stack(
            [np.broadcast_to(np.asarray(cols[f"orientation.{a}"], dtype=np.float64), (n,)) for a in "xyzw"]
        )
        rm = quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True)) @ r.T
        q2 = quat_from_matrices(rm)
        for i, a in enumerate("xyzw"):
            cols[f"orientation.{a}"] = q2[:, i]


def has_orientation(cols: dict[str, Any]) -> bool:
    """Whether the columns carry an estimated orientation (REP-145: covariance[0] = -1 means none)."""
    if not all(f"orientation.{a}" in cols for a in "xyzw"):
        return False
    cov = cols.get("orientation_covariance")
    if cov is not None:
        c = np.asarray(cov, dtype=np.float64)
        first = c[..., 0] if c.ndim else c
        if np.all(first == -1):
            return False
    n = _n(cols)
    q = np.column_stack([np.broadcast_to(np.asarray(cols[f"orientation.{a}"], dtype=np.float64), (n,)) for a in "xyzw"])
    norm = np.linalg.norm(q, axis=1)
    return bool(np.all(np.isfinite(norm)) and np.median(norm) > 0.5)


def fill_orientation(cols: dict[str, Any]) -> str | None:
    """Give columns without an orientation one from imufusion's AHRS; returns the note, or None
    when the columns had one. Without an accelerometer the orientation stays "not estimated"."""
    if has_orientation(cols):
        return None
    n = _n(cols)
    have_acc = any(f"linear_acceleration.{a}" in cols for a in "xyz")
    if not have_acc or n < 2:
        cols.update({"orientation.x": 0.0, "orientation.y": 0.0, "orientation.z": 0.0, "orientation.w": 1.0})
        cols["orientation_covariance"] = np.array([-1.0, 0, 0, 0, 0, 0, 0, 0, 0])
        return "no orientation and no accelerometer: orientation marked not estimated (covariance[0] = -1)"
    import imufusion  # noqa: PLC0415 - only where a log has no orientation

    t = np.asarray(cols["log_time"], dtype=np.int64)
    gyro = np.degrees(_vec(cols, "angular_velocity", n))
    acc = _vec(cols, "linear_acceleration", n) / G
    dt = np.diff(t, prepend=t[0]).astype(np.float64) / 1e9
    period = float(np.median(dt[1:])) if n > 1 and (dt[1:] > 0).any() else 0.01
    ahrs = imufusion.Ahrs()
    ahrs.set_sample_period(period)
    q = np.empty((n, 4))
    ok = np.isfinite(gyro).all(axis=1) & np.isfinite(acc).all(axis=1)
    for i in range(n):
        if ok[i]:
            ahrs.update_no_magnetometer(gyro[i], acc[i])
        q[i] = ahrs.get_quaternion()  # w, x, y, z
    for i, a in enumerate("wxyz"):
        cols[f"orientation.{a}"] = q[:, i]
    cols["orientation_covariance"] = np.zeros(9)
    return (
        f"no orientation in the log: estimated from gyro and accelerometer by imufusion's AHRS "
        f"(x-io Fusion, no magnetometer, {1 / period:.0f} Hz; roll and pitch are sound, heading starts at 0 and drifts)"
    )
