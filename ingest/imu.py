"""IMU streams of real logs: how good a stream is, how the sensor is mounted, and its orientation
where the log has none.

- ``score``: a stream's score on its data (gravity magnitude at rest near 9.81 m/s^2, gyro and
  accelerometer not constant, rate, fewest time problems), so that the best of several IMU streams
  feeds /imu.
- ``decide``: /imu brought to base_link from all the evidence the log has (the accelerometer's
  sign convention, NED/FRD, the mounting rotation from the at-rest phases and the direction of
  motion, the gyro's z sign, an orientation that contradicts them); ``apply_mount`` rotates the
  vectors and the orientation.
- ``fill_orientation``: an orientation from gyro and accelerometer by imufusion's AHRS (x-io
  Fusion) where the log has none (no field, a zero quaternion, or orientation_covariance[0] = -1
  as REP-145 marks "not estimated"), so that (0, 0, 0, 0) never reaches an analysis.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from workbench.core.config import G
from workbench.core.frames import enu_of, valid_fixes, yaw_of_quats
from workbench.core.plausibility import rest_tilt_warning
from workbench.core.rotations import matrix_from_rpy, quat_from_matrices, quat_to_matrix

VEC = ("angular_velocity", "linear_acceleration")
APPLY_ABOVE_DEG = 10.0  # auto mounting applies when gravity at rest is further than this from +z


def _vec(cols: dict[str, Any], key: str, n: int, at: np.ndarray | None = None) -> np.ndarray:
    """The (n, 3) vector ``key`` (rows ``at`` only: a mask or indices)."""
    parts = [np.asarray(cols.get(f"{key}.{a}", np.zeros(n)), dtype=np.float64) for a in "xyz"]
    return np.column_stack(parts if at is None else [v[at] for v in parts])


def _n(cols: dict[str, Any]) -> int:
    return int(np.asarray(cols["log_time"]).size)


def _norm3(cols: dict[str, Any], key: str, n: int) -> np.ndarray:
    """|v| of the vector ``key`` per sample, component by component (the same floats as
    ``np.linalg.norm(_vec(...), axis=1)``, without the (n, 3) copy)."""
    squares = np.zeros(n)
    for a in "xyz":
        squares += np.asarray(cols.get(f"{key}.{a}", np.zeros(n)), dtype=np.float64) ** 2
    return np.sqrt(squares)


def rest_mask(t: np.ndarray, wn: np.ndarray, an: np.ndarray) -> np.ndarray:
    """Samples where the vehicle stands still (``wn``, ``an``: the norms of the gyro and the
    accelerometer, ``_norm3``): little rotation, specific force near g and steady."""
    n = t.size
    if n < 5:
        return np.zeros(n, dtype=bool)
    win = max(3, min(n, round(0.5 / max(1e-3, float(np.median(np.diff(t))) / 1e9))))
    mean = _moving_mean(an, win)
    var = _moving_mean((an - mean) ** 2, win)
    return (wn < 0.05) & (np.abs(an - G) < 0.6) & (np.sqrt(var) < 0.15)


def _moving_mean(v: np.ndarray, win: int) -> np.ndarray:
    """``np.convolve(v, ones(win) / win, mode="same")`` by a cumulative sum: O(n), not O(n win)
    (sample i averages v[i - win // 2 .. i + (win - 1) // 2], zeros beyond the ends)."""
    n = v.size
    c = np.empty(n + 1)
    c[0] = 0.0
    np.cumsum(np.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0), out=c[1:])
    out = np.empty(n)
    lo_off, hi_off = win // 2, (win - 1) // 2 + 1  # sample i sums c[min(n, i + hi_off)] - c[max(0, i - lo_off)]
    inner = max(0, n - win + 1)  # the samples whose window lies inside: two slices of the sums
    np.subtract(c[win : win + inner], c[:inner], out=out[lo_off : lo_off + inner])
    out[lo_off : lo_off + inner] /= win
    for i in (np.arange(min(n, lo_off)), np.arange(max(lo_off + inner, min(n, lo_off)), n)):  # the ends
        out[i] = (c[np.minimum(n, i + hi_off)] - c[np.maximum(0, i - lo_off)]) / win
    return out


def score(cols: dict[str, Any], time_problems: int = 0) -> dict[str, float]:
    """A score in [0, 1] of an Imu stream's columns, with its parts."""
    with np.errstate(all="ignore"):  # a damaged log may hold absurd values; they only lower the score
        return _score(cols, time_problems)


def _score(cols: dict[str, Any], time_problems: int) -> dict[str, float]:
    n = _n(cols)
    if n < 2:
        return {"score": 0.0, "gravity": 0.0, "alive": 0.0, "rate": 0.0, "time": 0.0, "g_median": 0.0}
    t = np.asarray(cols["log_time"], dtype=np.int64)
    an = _norm3(cols, "linear_acceleration", n)
    rest = rest_mask(t, _norm3(cols, "angular_velocity", n), an)
    if rest.sum() >= 10:
        an = an[rest]
    g_med = float(np.nanmedian(an)) if an.size else 0.0
    gravity = math.exp(-(((g_med - G) / 0.7) ** 2)) if math.isfinite(g_med) else 0.0

    def spread(key: str) -> float:  # the largest std of the vector's three components
        return max(float(np.nanstd(np.asarray(cols.get(f"{key}.{a}", np.zeros(n)), dtype=np.float64))) for a in "xyz")

    alive = float(spread("angular_velocity") > 1e-5) * 0.5 + float(spread("linear_acceleration") > 1e-4) * 0.5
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


def matrix_rpy(r: np.ndarray) -> tuple[float, float, float]:
    pitch = -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))
    return math.atan2(float(r[2, 1]), float(r[2, 2])), pitch, math.atan2(float(r[1, 0]), float(r[0, 0]))


def _estimate_mount(cols: dict[str, Any], rest: np.ndarray) -> dict[str, Any]:
    """The sensor's rotation to base_link (v_base = R v_sensor) from the accelerometer at rest
    (read as specific force) and the direction of motion."""
    n = _n(cols)
    gyro, acc = _vec(cols, "angular_velocity", n), _vec(cols, "linear_acceleration", n)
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
        r = matrix_from_rpy(0.0, 0.0, yaw) @ r
    roll, pitch, yaw_all = matrix_rpy(r)
    out.update(
        found=True,
        gravity_off_z_deg=round(tilt, 2),
        rotation_rpy_deg=[round(math.degrees(x), 2) for x in (roll, pitch, yaw_all)],
        yaw_from_motion=yaw is not None,
        matrix=r.tolist(),
    )
    return out


# ============================================================================== evidence


@dataclass
class YawReference:
    """A yaw rate of the vehicle from another sensor (odometry, GNSS course), rad/s, world z up."""

    name: str
    t_ns: np.ndarray
    rate: np.ndarray


CHECK_PAIRS = 20_000  # samples an orientation check looks at, at most
MIN_TURN_RAD_S = 0.02  # a reference must turn at least this much (std) to be compared with the gyro
AGREE_R = 0.5  # |Pearson r| above which two yaw rates are taken to agree (+) or oppose (-)


def _unit_quats(cols: dict[str, Any], at: np.ndarray | None = None) -> np.ndarray:
    """The orientation's unit quaternions (rows ``at`` only: a mask or indices)."""
    n = _n(cols)
    parts = [np.broadcast_to(np.asarray(cols[f"orientation.{a}"], dtype=np.float64), (n,)) for a in "xyzw"]
    q = np.column_stack(parts if at is None else [v[at] for v in parts])
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _quat_matrices(q: np.ndarray) -> np.ndarray:
    return quat_to_matrix(q)


def body_rates(t_ns: np.ndarray, r_ws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(midpoint times, body angular rates (n-1, 3)) that an orientation series implies."""
    dt = np.diff(t_ns).astype(np.float64) / 1e9
    d = np.einsum("nji,njk->nik", r_ws[:-1], r_ws[1:])  # R_k^T R_k+1
    w = np.column_stack([d[:, 2, 1] - d[:, 1, 2], d[:, 0, 2] - d[:, 2, 0], d[:, 1, 0] - d[:, 0, 1]]) / 2
    with np.errstate(all="ignore"):
        w = w / dt[:, None]
    w[~(dt > 0)] = np.nan
    return (t_ns[:-1] + t_ns[1:]) // 2, w


def _corr(a: np.ndarray, b: np.ndarray) -> float | None:
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 20 or np.std(a[ok]) < 1e-9 or np.std(b[ok]) < 1e-9:
        return None
    return round(float(np.corrcoef(a[ok], b[ok])[0, 1]), 3)


def _smoothed_at(t_ns: np.ndarray, v: np.ndarray, t_query: np.ndarray, period_s: float) -> np.ndarray:
    """``v`` averaged over ``period_s`` around each query time (linear between samples)."""
    if t_ns.size < 2:
        return np.full(t_query.size, np.nan)
    dt = max(1e-6, float(np.median(np.diff(t_ns))) / 1e9)
    k = max(1, round(period_s / dt))
    sm = _moving_mean(v, k)
    out = np.interp(t_query, t_ns, sm)
    out[(t_query < t_ns[0]) | (t_query > t_ns[-1])] = np.nan
    return out


def yaw_correlation(t_ns: np.ndarray, gyro_z: np.ndarray, ref: YawReference) -> float | None:
    """Pearson r of the gyro's z rate against a reference yaw rate, on the reference's times, where
    the reference turns enough to say anything (None otherwise)."""
    ok = np.isfinite(ref.rate)
    if ok.sum() < 20 or float(np.std(ref.rate[ok])) < MIN_TURN_RAD_S:
        return None
    tr = ref.t_ns[ok]
    period = float(np.median(np.diff(tr))) / 1e9 if tr.size > 1 else 0.1
    return _corr(_smoothed_at(t_ns, gyro_z, tr, period), ref.rate[ok])


def yaw_references(streams: dict[str, dict[str, Any]]) -> list[YawReference]:
    """The vehicle's yaw rate from the other contract topics of the log: /odom's twist and its pose's
    heading, and the course of /gps's fixes while the vehicle moves (> 0.3 m/s)."""
    out: list[YawReference] = []
    with np.errstate(all="ignore"):
        odom = streams.get("/odom")
        if odom is not None and "twist.twist.angular.z" in odom:
            t = np.asarray(odom["log_time"], dtype=np.int64)
            out.append(
                YawReference("/odom twist.angular.z", t, np.asarray(odom["twist.twist.angular.z"], dtype=np.float64))
            )
            if all(f"pose.pose.orientation.{a}" in odom for a in "xyzw") and t.size > 2:
                yaw = np.unwrap(
                    yaw_of_quats(*(np.asarray(odom[f"pose.pose.orientation.{a}"], dtype=np.float64) for a in "xyzw"))
                )
                dt = np.diff(t) / 1e9
                rate = np.where(dt > 0, np.diff(yaw) / np.where(dt > 0, dt, 1.0), np.nan)
                if np.nanstd(rate) > 0:
                    out.append(YawReference("/odom pose heading", (t[:-1] + t[1:]) // 2, rate))
        gps = streams.get("/gps")
        if gps is not None and "latitude" in gps and "longitude" in gps:
            t = np.asarray(gps["log_time"], dtype=np.int64)
            lat = np.asarray(gps["latitude"], dtype=np.float64)
            lon = np.asarray(gps["longitude"], dtype=np.float64)
            ok = valid_fixes(lat, lon)
            if ok.sum() > 3:
                t, lat, lon = t[ok], lat[ok], lon[ok]
                e, nn = enu_of(lat, lon)
                dt = np.diff(t) / 1e9
                de, dn = np.diff(e), np.diff(nn)
                speed = np.hypot(de, dn) / np.where(dt > 0, dt, np.nan)
                course = np.unwrap(np.arctan2(dn, de))
                tm = (t[:-1] + t[1:]) // 2
                rate = np.diff(course) / (np.diff(tm) / 1e9)
                rate[~((speed[:-1] > 0.3) & (speed[1:] > 0.3))] = np.nan
                out.append(YawReference("/gps course", tm[1:] // 2 + tm[:-1] // 2, rate))
    return out


ACCEL_CONVENTIONS = ("auto", "specific-force", "gravity")
GIVEN = "given by --imu-mount"  # MountDecision.applied, besides "auto: ..." and False
NOT_APPLIED = "not applied (--imu-mount none)"
NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FRD_TO_FLU = np.diag([1.0, -1.0, -1.0])  # a body rotation: 180 deg about x


@dataclass
class MountDecision:
    """How /imu reached base_link: the accelerometer's sign convention, the mounting rotation, the
    gyro's z sign and the orientation, each with the evidence it rests on (ingest report)."""

    rest_samples: int = 0
    found: bool = False  # a phase at rest was found (gravity could be measured)
    why: str = ""
    accel_convention: str = "specific force"  # or "gravity (sign inverted)"
    accel_how: str = "as logged"
    frames: str = "ENU/FLU (REP-103)"  # or "NED/FRD (converted)"
    gravity_off_z_deg: float | None = None  # after the accelerometer convention
    rotation_rpy_deg: list[float] | None = None
    yaw_from_motion: bool = False
    applied: str | bool = False
    gyro_z: str = "as logged"
    orientation: str = "none in the log"
    orientation_gravity_deg: float | None = None  # at rest: accelerometer against the orientation's gravity
    orientation_yaw_r: float | None = None  # orientation's own yaw rate against the gyro z
    gyro_yaw_r: dict[str, float] = field(default_factory=dict)  # gyro z against each reference
    rest_tilt_deg: float | None = None  # as written: how far from level the vehicle stands at rest
    evidence: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _orientation_check(cols: dict[str, Any], rest: np.ndarray) -> tuple[float | None, float | None]:
    """(angle at rest between the accelerometer and the gravity the orientation implies, r of the
    orientation's own yaw rate against gyro z)."""
    if not has_orientation(cols):
        return None, None
    n = _n(cols)
    t = np.asarray(cols["log_time"], dtype=np.int64)
    # at most CHECK_PAIRS samples (and pairs of neighbours): a correlation and a median need no more
    step = max(1, n // CHECK_PAIRS)
    grav = None
    at_rest = np.nonzero(rest)[0][::step]
    if at_rest.size >= 10:
        pred = np.nanmedian(_quat_matrices(_unit_quats(cols, at_rest))[:, 2, :], axis=0)  # R^T e_z, sensor frame
        grav = round(_angle_deg(np.nanmedian(_vec(cols, "linear_acceleration", n, at_rest), axis=0), pred), 2)
    r_yaw = None
    if n > 20:
        k = np.arange(0, n - 1, step)
        rm = _quat_matrices(_unit_quats(cols, np.concatenate([k, k + 1])))
        pairs = np.stack([rm[: k.size], rm[k.size :]], axis=1).reshape(-1, 3, 3)
        tt = np.stack([t[k], t[k + 1]], axis=1).reshape(-1)
        _tm, w = body_rates(tt, pairs)
        w = w[::2]  # each pair's own rate (the odd rows join one pair to the next)
        gz = np.asarray(cols.get("angular_velocity.z", np.zeros(n)), dtype=np.float64)
        r_yaw = _corr((gz[k] + gz[k + 1]) / 2, w[:, 2]) if np.nanstd(w[:, 2]) > MIN_TURN_RAD_S else None
    return grav, r_yaw


def _gyro_refs(cols: dict[str, Any], refs: list[YawReference]) -> dict[str, float]:
    n = _n(cols)
    t = np.asarray(cols["log_time"], dtype=np.int64)
    gz = np.asarray(cols.get("angular_velocity.z", np.zeros(n)), dtype=np.float64)
    out = {}
    for ref in refs:
        r = yaw_correlation(t, gz, ref)
        if r is not None:
            out[ref.name] = r
    return out


def _set_vec(cols: dict[str, Any], key: str, v: np.ndarray) -> None:
    for i, a in enumerate("xyz"):
        cols[f"{key}.{a}"] = v[:, i]


def decide(
    cols: dict[str, Any],
    mode: str,
    given: np.ndarray | None,
    accel: str = "auto",
    refs: list[YawReference] | None = None,
) -> MountDecision:
    """Bring an Imu's columns to base_link from all the evidence the log has, in place.

    Conventions are told apart from mountings: an accelerometer that reports gravity (it reads
    -g on z at rest while the logged orientation says level) is negated, not rotated; a sensor
    whose gyro z opposes the vehicle's yaw rate (odometry, GNSS course) while its accelerometer
    reads -g is NED/FRD (rotated 180 deg about x, its orientation re-expressed ENU/FLU). Where
    the evidence disagrees, the decision says so with the numbers; an orientation that contradicts
    the written gyro or accelerometer is replaced by one estimated from them (never written).
    With nothing to tell the two apart, one flipped sign is taken over a whole foreign frame
    convention: a ROS message claims REP-103/145, and the autopilot readers convert FRD already."""
    with np.errstate(all="ignore"):
        return _decide(cols, mode, given, accel, refs or [])


def _accel_convention(
    d: MountDecision,
    accel: str,
    f: np.ndarray | None,
    grav0: float | None,
    yaw_r0: float | None,
    opposed: list[str],
    agreed: list[str],
    had_orientation: bool,
    any_refs: bool,
) -> tuple[bool, bool]:
    """(negate the accelerometer, the sensor is NED/FRD): what the accelerometer reports, from
    the flag, the reading at rest, the logged orientation and the gyro's yaw against the vehicle's."""
    down = f is not None and _angle_deg(f, np.array([0.0, 0.0, 1.0])) > 150.0
    frd = False
    if accel != "auto":
        negate = accel == "gravity"
        d.accel_how = f"given (--accel-convention {accel})"
    elif f is None:
        negate = False
        d.accel_how = "as logged (no phase at rest to tell)"
    elif grav0 is not None and grav0 > 150.0:
        # The orientation and the accelerometer disagree by a sign: either the driver reports
        # gravity, or the whole sensor is NED/FRD. The vehicle's yaw tells the two apart.
        frd = bool(opposed) and not agreed
        negate = not frd
        d.accel_how = f"auto: at rest it reads {grav0:.0f} deg from the gravity of the logged orientation" + (
            f" and gyro z opposes {', '.join(opposed)}: a NED/FRD sensor"
            if frd
            else (
                f" while gyro z agrees with the orientation's own yaw rate (r = {yaw_r0:+.2f})"
                if yaw_r0 is not None and yaw_r0 >= AGREE_R
                else " and nothing in the log says the sensor is NED/FRD"
            )
            + ": the driver reports gravity, not specific force"
        )
    elif down and not had_orientation and agreed and not opposed:
        negate = True
        d.accel_how = (
            f"auto: it reads -g on z at rest while gyro z agrees with {', '.join(agreed)} (an upside-down sensor "
            "would oppose it): the driver reports gravity, not specific force"
        )
    else:
        negate = False
        if down and not had_orientation and not any_refs:
            d.warnings.append(
                "/imu: the accelerometer reads -g on z at rest and nothing else in the log (no orientation, no turning "
                "odometry or GNSS course) tells an upside-down sensor from a driver that reports gravity; taken as "
                "mounted upside down. If the sensor sits upright: --accel-convention gravity"
            )
    return negate, frd


def _gyro_sign(d: MountDecision, cols: dict[str, Any], refs: list[YawReference], rest: np.ndarray, n: int) -> None:
    """The gyro's yaw against the vehicle's, once the sensor is in base_link: inverted only
    where two independent sources oppose it and none backs it."""
    refs_r = _gyro_refs(cols, refs)
    d.gyro_yaw_r = refs_r
    opp = {k: r for k, r in refs_r.items() if r <= -AGREE_R}
    agr = {k: r for k, r in refs_r.items() if r >= AGREE_R}
    yaw_r = None
    if opp:  # the orientation's own vote, only where the gyro is in question
        _, yaw_r = _orientation_check(cols, rest)
    if opp and agr:
        d.warnings.append(
            "/imu: the yaw references disagree about the gyro's z sign: "
            + ", ".join(f"{k} r = {r:+.2f}" for k, r in refs_r.items())
            + "; nothing was changed: check the odometry's and the IMU's signs"
        )
    if opp and not agr:
        said = ", ".join(f"{k} (r = {r:+.2f})" for k, r in opp.items())
        # independent sources: the odometry (twist and pose are one), the GNSS, the orientation
        against = {k.split()[0] for k in opp} | ({"orientation"} if yaw_r is not None and yaw_r <= -AGREE_R else set())
        backs = yaw_r is not None and yaw_r >= AGREE_R
        if len(against) >= 2 and not backs:
            g = _vec(cols, "angular_velocity", n)
            g[:, 2] = -g[:, 2]
            _set_vec(cols, "angular_velocity", g)
            d.gyro_z = f"inverted: gyro z opposed {said}" + (
                f" and the orientation's own yaw rate (r = {yaw_r:+.2f})"
                if yaw_r is not None and yaw_r <= -AGREE_R
                else ""
            )
            d.warnings.append(f"/imu: gyro z is anti-correlated with {said}: its sign was inverted (an inverted axis)")
        else:
            d.warnings.append(
                f"/imu: gyro z is anti-correlated with {said}; one source against another cannot say which is wrong, "
                "so nothing was changed: check the IMU's z axis and the odometry's sign"
            )


def _check_orientation(
    d: MountDecision, cols: dict[str, Any], rest: np.ndarray, had_orientation: bool, frd: bool
) -> None:
    """Never write an orientation that contradicts the written gyro or accelerometer (the phases
    at rest depend on the vectors' norms, which no step before changes)."""
    grav, yaw_r = _orientation_check(cols, rest)
    d.orientation_gravity_deg, d.orientation_yaw_r = grav, yaw_r
    bad = []
    if grav is not None and grav > 30.0:
        bad.append(f"at rest its gravity is {grav:.0f} deg from the accelerometer's")
    if yaw_r is not None and yaw_r <= -AGREE_R:
        bad.append(f"its yaw rate opposes gyro z (r = {yaw_r:+.2f})")
    if bad:
        for key in ("orientation.x", "orientation.y", "orientation.z", "orientation.w", "orientation_covariance"):
            cols.pop(key, None)
        d.orientation = (
            "replaced (estimated from gyro and accelerometer): the logged one contradicts them: " + "; ".join(bad)
        )
        d.warnings.append(
            f"/imu: the logged orientation contradicts the written gyro/accelerometer ({'; '.join(bad)}); replaced by an estimate"
        )
    elif had_orientation:
        d.orientation = (
            "logged"
            + (", re-expressed ENU/FLU" if frd else "")
            + (", rotated with the mounting" if d.applied and d.applied != NOT_APPLIED else "")
        )


def _rest_tilt(d: MountDecision, cols: dict[str, Any], rest: np.ndarray, n: int) -> None:
    """The tilt at rest of what is written (a warning where a vehicle at rest could not be so)."""
    if rest.sum() >= 10:
        tilt = _angle_deg(np.nanmedian(_vec(cols, "linear_acceleration", n, rest), axis=0), np.array([0.0, 0.0, 1.0]))
        if has_orientation(cols):
            rz = _quat_matrices(_unit_quats(cols, rest))[:, 2, 2]
            tilt = max(tilt, math.degrees(math.acos(max(-1.0, min(1.0, float(np.nanmedian(rz)))))))
        d.rest_tilt_deg = round(tilt, 2)
        w = rest_tilt_warning(tilt, "/imu")
        if w:
            d.warnings.append(w)


def _decide(
    cols: dict[str, Any], mode: str, given: np.ndarray | None, accel: str, refs: list[YawReference]
) -> MountDecision:
    n = _n(cols)
    t = np.asarray(cols["log_time"], dtype=np.int64)
    rest = rest_mask(t, _norm3(cols, "angular_velocity", n), _norm3(cols, "linear_acceleration", n))
    d = MountDecision(rest_samples=int(rest.sum()))
    had_orientation = has_orientation(cols)
    grav0, yaw_r0 = _orientation_check(cols, rest)
    refs_r0 = _gyro_refs(cols, refs)
    if had_orientation:
        d.orientation = "logged"
        if grav0 is not None:
            d.evidence.append(
                f"at rest the accelerometer is {grav0:.1f} deg from the gravity the logged orientation implies"
            )
        if yaw_r0 is not None:
            d.evidence.append(f"the logged orientation's yaw rate against gyro z: r = {yaw_r0:+.3f}")
    for name, r in refs_r0.items():
        d.evidence.append(f"gyro z against {name}: r = {r:+.3f}")
    opposed = [k for k, r in refs_r0.items() if r <= -AGREE_R]
    agreed = [k for k, r in refs_r0.items() if r >= AGREE_R]
    f = np.nanmedian(_vec(cols, "linear_acceleration", n, rest), axis=0) if rest.sum() >= 10 else None
    negate, frd = _accel_convention(d, accel, f, grav0, yaw_r0, opposed, agreed, had_orientation, bool(refs_r0))
    if negate:
        _set_vec(cols, "linear_acceleration", -_vec(cols, "linear_acceleration", n))
        d.accel_convention = "gravity (sign inverted)"
        d.evidence.append("accelerometer negated: specific force = -reading")
    if frd:
        d.frames = "NED/FRD (converted to ENU/FLU)"
        _set_vec(cols, "angular_velocity", _vec(cols, "angular_velocity", n) @ FRD_TO_FLU.T)
        _set_vec(cols, "linear_acceleration", _vec(cols, "linear_acceleration", n) @ FRD_TO_FLU.T)
        if had_orientation:
            rm = NED_TO_ENU @ _quat_matrices(_unit_quats(cols)) @ FRD_TO_FLU
            _set_quats(cols, rm)
    est = _estimate_mount(cols, rest)
    d.found = bool(est.get("found"))
    d.why = str(est.get("why", ""))
    if d.found:
        d.gravity_off_z_deg = est["gravity_off_z_deg"]
        d.rotation_rpy_deg = est["rotation_rpy_deg"]
        d.yaw_from_motion = bool(est["yaw_from_motion"])
    if mode == "given" and given is not None:
        apply_mount(cols, given)
        d.applied = GIVEN
    elif mode == "auto" and d.found and (d.gravity_off_z_deg or 0.0) > APPLY_ABOVE_DEG:
        apply_mount(cols, np.array(est["matrix"]))
        d.applied = f"auto: gravity at rest {d.gravity_off_z_deg:.1f} deg from base_link +z (> {APPLY_ABOVE_DEG:g})"
    elif mode != "auto":
        d.applied = NOT_APPLIED
    _gyro_sign(d, cols, refs, rest, n)
    _check_orientation(d, cols, rest, had_orientation, frd)
    _rest_tilt(d, cols, rest, n)
    return d


def _set_quats(cols: dict[str, Any], rm: np.ndarray) -> None:
    q = quat_from_matrices(rm)
    for i, a in enumerate("xyzw"):
        cols[f"orientation.{a}"] = q[:, i]


def apply_mount(cols: dict[str, Any], r: np.ndarray) -> None:
    """Rotate an Imu's vectors by R (v_base = R v_sensor) and its orientation (R_wb = R_ws R^T), in place."""
    n = _n(cols)
    for key in VEC:
        if any(f"{key}.{a}" in cols for a in "xyz"):
            v = _vec(cols, key, n) @ r.T
            for i, a in enumerate("xyz"):
                cols[f"{key}.{a}"] = v[:, i]
    if has_orientation(cols):
        _set_quats(cols, _quat_matrices(_unit_quats(cols)) @ r.T)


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
    squares = np.zeros(n)
    for a in "xyzw":  # |q| component by component (the order of np.linalg.norm's sum; no (n, 4) copy)
        squares += np.broadcast_to(np.asarray(cols[f"orientation.{a}"], dtype=np.float64), (n,)) ** 2
    norm = np.sqrt(squares)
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
