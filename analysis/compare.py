"""Virtual vs real (the paper's Fig. 13), open-loop windows, and the kinematics fit.

Compare: each run's centre speed comes from the ground truth it has, never from commands:
``/odom`` twist, else the wheel (track) speeds of ``/tracks/state`` through the wheel radius
(which sees no slip), else positions of ``/gps``; a run with none of them has no speed to
compare. Heading comes from the IMU's orientation, else ``/odom``'s, else the integrated gyro;
the yaw rate from the gyro, else ``/odom``. Two runs on one clock (a twin replayed from the other
run names it in ``replay_of``) are compared sample for sample; other runs are put on one 20 Hz
grid from their start of motion and the lag is refined by cross-correlation, and unless their
metadata link them (``replay_of``, ``twin``) the result carries a warning (``strict``: an error).
We report the steady-state average relative error of the centre speed (of 1 s means, where both
runs accelerate less than 0.15 m/s^2 per 2.8 m/s of top speed), the maximum heading
error, the yaw-rate RMSE, roll and pitch errors where both runs have an orientation, and per
channel RMSE, MAE, peak error and lag. The paper's 6.5% and 2 deg are given beside comparisons
against real logs only; a run marked synthetic (the sample rig logs are made by this simulator)
makes the comparison a self-consistency check, and it says so.

Windows (``window_s``): open-loop prediction over consecutive windows of the reference run. At
each window start the heading restarts from the reference's; the twin's own yaw rate carries it
to the end of the window, where the error is taken; the speed ARE is taken per window. The drive's
state carries over from the twin's continuous replay (its commands are known for the whole run).

Kinematics: yaw rate = (v_r - v_l) / W + b by least squares on samples that turn, with a 95%
confidence interval; W is reported next to the paper's D + 2b and checked against the gauge.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from analysis.derived import attitude, derivative
from analysis.frames import AnalysisError, topic_frame
from workbench.core.config import Config
from workbench.core.frames import enu_of, valid_fixes, yaw_of_quats
from workbench.core.logfile import LogReader
from workbench.core.stats import t95

GRID_HZ = 20.0
MAX_LAG_S = 3.0
PAPER_SPEED_ARE_PCT = 6.5
PAPER_HEADING_DEG = 2.0


def motion_threshold(config: Config) -> float:
    """A vehicle moves once its centre speed passes this: 0.2 m/s, or a tenth of its top speed."""
    return min(0.2, 0.1 * config.vehicle.v_max_mps)


@dataclass(frozen=True)
class Errors:
    """One channel's errors, twin minus run: RMSE, MAE, the peak (signed) and the lag (s)."""

    rmse: float
    mae: float
    peak_error: float
    lag_s: float


@dataclass(frozen=True)
class Spread:
    """The median and 90th percentile of a set of errors (None when there are none)."""

    median: float | None
    p90: float | None

    @classmethod
    def of(cls, x: list[float]) -> Spread:
        return cls(float(np.median(x)), float(np.percentile(x, 90))) if x else cls(None, None)


@dataclass(frozen=True)
class WindowErrors:
    """Open-loop errors over consecutive windows (see ``window_errors``)."""

    windows: int
    window_s: float
    heading_error_deg: Spread
    speed_are_pct: float | None  # the median
    speed_are_p90_pct: float | None
    speed_windows: int
    heading_errors_deg: tuple[float, ...]
    speed_ares_pct: tuple[float, ...]


@dataclass(frozen=True)
class Sources:
    """Where a quantity came from, in the twin and in the run."""

    sim: str | None
    field: str | None


@dataclass(frozen=True)
class Comparison:
    """A twin against a run (``compare``): alignment, the headline errors, per-channel errors and,
    with ``window_s``, the open-loop windows."""

    sim: str
    field: str
    label: str
    real_reference: bool
    linked: str | None
    warnings: tuple[str, ...]
    start_offset_s: float
    sim_motion_start_ns: int
    field_motion_start_ns: int
    lag_s: float
    overlap_s: float
    speed_source: str | None  # the run's
    speed_sources: Sources
    heading_sources: Sources
    yaw_rate_sources: Sources
    alignment: str
    steady_fraction: float
    speed_are_pct: float | None
    heading_max_error_deg: float
    yaw_rate_rmse_rad_s: float | None
    paper_speed_are_pct: float | None
    paper_heading_max_error_deg: float | None
    channels: dict[str, Errors]
    windows: WindowErrors | None = None

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        if self.windows is None:
            del out["windows"]
        return out


@dataclass
class Run:
    """What a comparison reads of one run."""

    path: Path
    meta: dict[str, str]
    speed: tuple[np.ndarray, np.ndarray] | None
    speed_source: str | None
    heading: tuple[np.ndarray, np.ndarray]  # unwrapped, rad
    heading_source: str
    yaw_rate: tuple[np.ndarray, np.ndarray] | None
    yaw_rate_source: str | None
    tilt: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # t, roll, pitch (rad) from the IMU's orientation
    types: dict[str, str] = field(default_factory=dict)  # topic -> message type, of every topic with messages

    @property
    def synthetic(self) -> bool:
        return self.meta.get("source") == "sim" or self.meta.get("synthetic", "").lower() == "true"


def _orientation_valid(imu: Any) -> bool:
    if "orientation.w" not in imu.columns or imu.height == 0:
        return False
    cov = imu["orientation_covariance"].to_list()[0] if "orientation_covariance" in imu.columns else [0.0]
    if cov and cov[0] == -1:
        return False
    q = np.column_stack([imu[f"orientation.{a}"].to_numpy() for a in "xyzw"])
    norm = np.linalg.norm(q, axis=1)
    return bool(np.isfinite(norm).all() and np.abs(norm - 1).max() < 0.05)


def read_run(path: str | Path, config: Config, radius: float | None = None, speed_from: str | None = None) -> Run:
    """The signals of a run; ``speed_from="wheels"`` takes its speed from its wheel speeds
    even where it has /odom (to compare like with like against a run that has only those)."""
    p = Path(path)
    r = radius if radius is not None else config.drive_wheel_radius_m
    try:
        with LogReader(p) as rd:
            types = {t: info.msgtype for t, info in rd.topics().items() if info.count}
            topics = set(types)
            meta = rd.metadata().get("run", {})
    except FileNotFoundError:
        raise AnalysisError(f"{p}: no such run file") from None
    if "/imu" not in topics and "/odom" not in topics:
        raise AnalysisError(f"{p}: neither /imu nor /odom: nothing to take a heading from")
    imu = topic_frame(p, "/imu") if "/imu" in topics else None
    od = topic_frame(p, "/odom") if "/odom" in topics else None

    speed, speed_src = None, None
    if od is not None and not (speed_from == "wheels" and "/tracks/state" in topics):
        speed, speed_src = (od["log_time"].to_numpy(), od["twist.twist.linear.x"].to_numpy()), "/odom twist"
    elif "/tracks/state" in topics:
        tr = topic_frame(p, "/tracks/state")
        vel = np.asarray(np.stack(tr["velocity"].to_list()), dtype=np.float64).reshape(tr.height, -1)
        if vel.shape[1] >= 2:
            speed = (tr["log_time"].to_numpy(), 0.5 * (vel[:, 0] + vel[:, 1]) * r)
            speed_src = f"/tracks/state wheel speeds x {r:.4g} m (no slip seen)"
    elif (gv := gnss_velocity(p, types)) is not None:
        speed, speed_src = (gv[0], np.hypot(gv[1], gv[2])), f"{gv[3]} (GNSS velocity)"
    elif "/gps" in topics:
        gps = topic_frame(p, "/gps")
        lat, lon = gps["latitude"].to_numpy(), gps["longitude"].to_numpy()
        ok = valid_fixes(lat, lon)
        if ok.sum() >= 10:
            t = gps["log_time"].to_numpy()[ok]
            east, north = enu_of(lat[ok], lon[ok])
            kw = config.analysis.kinematic_window
            ve, vn = derivative(t, east, config.analysis, kw), derivative(t, north, config.analysis, kw)
            speed, speed_src = (t, np.hypot(ve, vn)), "/gps positions (differentiated)"

    if imu is not None and _orientation_valid(imu):
        att = attitude(imu)
        heading = (imu["log_time"].to_numpy(), np.unwrap(att["yaw"].to_numpy()))
        head_src = "/imu orientation"
        tilt = (imu["log_time"].to_numpy(), att["roll"].to_numpy(), att["pitch"].to_numpy())
    elif od is not None:
        yaw = yaw_of_quats(*(od[f"pose.pose.orientation.{a}"].to_numpy() for a in "xyzw"))
        heading = (od["log_time"].to_numpy(), np.unwrap(yaw))
        head_src, tilt = "/odom orientation", None
    else:
        assert imu is not None
        t = imu["log_time"].to_numpy()
        wz = np.nan_to_num(imu["angular_velocity.z"].to_numpy())
        heading = (t, np.concatenate([[0.0], np.cumsum(0.5 * (wz[1:] + wz[:-1]) * np.diff(t) / 1e9)]))
        head_src, tilt = "integrated gyro z", None

    if imu is not None:
        yaw_rate, rate_src = (imu["log_time"].to_numpy(), imu["angular_velocity.z"].to_numpy()), "/imu gyro z"
    elif od is not None:
        yaw_rate, rate_src = (od["log_time"].to_numpy(), od["twist.twist.angular.z"].to_numpy()), "/odom twist"
    else:  # pragma: no cover - one of the two exists (checked above)
        yaw_rate, rate_src = None, None
    return Run(p, meta, speed, speed_src, heading, head_src, yaw_rate, rate_src, tilt, types)


GNSS_WORDS = ("gps", "gnss", "navsat", "fix")
VELOCITY_TYPES = {
    "geometry_msgs/msg/TwistWithCovarianceStamped": "twist.twist.linear",
    "geometry_msgs/msg/TwistStamped": "twist.linear",
}


def gnss_velocity(path: Path, types: dict[str, str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, str] | None:
    """(t, east, north velocity, topic) of a GNSS receiver's velocity stream (a Twist(WithCovariance)
    Stamped whose name says GNSS and velocity, e.g. /gps/fix_velocity: ENU by the NavSat drivers)."""
    for topic, mt in sorted(types.items()):
        name = topic.lower()
        if mt in VELOCITY_TYPES and any(w in name for w in GNSS_WORDS) and "vel" in name:
            f = topic_frame(path, topic)
            pre = VELOCITY_TYPES[mt]
            return f["log_time"].to_numpy(), f[f"{pre}.x"].to_numpy(), f[f"{pre}.y"].to_numpy(), topic
    return None


def gnss_heading(path: Path, types: dict[str, str]) -> tuple[np.ndarray, np.ndarray, str] | None:
    """(t, yaw rad, topic) of a GNSS heading stream: a sensor_msgs/Imu whose name says GNSS and
    heading (a moving-base receiver's orientation, e.g. /gps/navheading)."""
    for topic, mt in sorted(types.items()):
        name = topic.lower()
        if mt == "sensor_msgs/msg/Imu" and topic != "/imu" and "heading" in name and any(w in name for w in GNSS_WORDS):
            f = topic_frame(path, topic)
            return f["log_time"].to_numpy(), yaw_of_quats(*(f[f"orientation.{a}"].to_numpy() for a in "xyzw")), topic
    return None


@dataclass
class FieldMotion:
    """How a field run moved by its own sensors: speed from the best source, and the IMU's heading
    set beside a second heading source (GNSS heading, else GNSS course while moving)."""

    speed_source: str | None
    speed_max_m_s: float | None
    speed_median_m_s: float | None
    moving_fraction: float | None  # of the speed samples above 0.05 m/s
    distance_m: float | None
    heading_source: str | None  # the second heading source
    heading_offset_deg: float | None  # its circular mean difference to the IMU's yaw
    heading_rms_deg: float | None  # the RMS of the rest
    heading_samples: int = 0


def field_motion(path: str | Path, config: Config) -> FieldMotion:
    p = Path(path)
    run = read_run(p, config)
    types = run.types
    out = FieldMotion(run.speed_source, None, None, None, None, None, None, None)
    if run.speed is not None:
        t, v = run.speed
        ok = np.isfinite(v)
        if ok.sum() >= 2:
            tt, vv = t[ok].astype(np.float64) / 1e9, np.abs(v[ok])
            out.speed_max_m_s = float(vv.max())
            out.speed_median_m_s = float(np.median(vv))
            out.moving_fraction = float((vv > 0.05).mean())
            out.distance_m = float(np.sum(0.5 * (vv[1:] + vv[:-1]) * np.diff(tt)))
    second = gnss_heading(p, types)
    if second is None and (gv := gnss_velocity(p, types)) is not None:
        moving = np.hypot(gv[1], gv[2]) > 0.3
        if moving.sum() >= 5:
            second = (gv[0][moving], np.arctan2(gv[2][moving], gv[1][moving]), f"{gv[3]} course (moving > 0.3 m/s)")
    if second is not None and run.heading_source == "/imu orientation":
        th, yaw2, src = second
        t1, yaw1 = run.heading
        inside = (th >= t1[0]) & (th <= t1[-1])
        if inside.sum() >= 5:
            y1 = np.interp(th[inside].astype(np.float64), t1.astype(np.float64), yaw1)
            d = np.angle(np.exp(1j * (yaw2[inside] - y1)))
            off = float(np.angle(np.mean(np.exp(1j * d))))
            rest = np.angle(np.exp(1j * (d - off)))
            out.heading_source = src
            out.heading_offset_deg = math.degrees(off)
            out.heading_rms_deg = math.degrees(float(np.sqrt(np.mean(rest**2))))
            out.heading_samples = int(inside.sum())
    return out


def vehicle_fit(run: Run, config: Config, radius: float | None = None) -> list[str]:
    """Warnings where the vehicle description does not fit a run (``read_run``'s): its wheel radius
    turns the logged wheel speeds (/tracks/state) or commands (/tracks/cmd) into speeds far from
    the measured one (/odom or GNSS), or its motion threshold lies above every speed the log
    commands."""
    p, types = run.path, run.types
    r = radius if radius is not None else config.drive_wheel_radius_m
    out: list[str] = []
    name = config.drive.vehicle
    measured = run.speed if run.speed_source and not run.speed_source.startswith("/tracks/state") else None
    for topic in ("/tracks/state", "/tracks/cmd"):
        if topic not in types or measured is None:
            continue
        f = topic_frame(p, topic)
        t = f["log_time"].to_numpy()
        m = np.interp(t.astype(np.float64), measured[0].astype(np.float64), measured[1])

        def ratio_of(v: np.ndarray, m: np.ndarray = m) -> float | None:
            wheel = 0.5 * (v[:, 0] + v[:, 1]) * r
            ok = np.isfinite(wheel) & np.isfinite(m) & (np.abs(m) > 0.02) & (np.abs(wheel) > 1e-6)
            return float(np.median(wheel[ok] / m[ok])) if ok.sum() >= 20 else None

        vel = np.asarray(np.stack(f["velocity"].to_list()), dtype=np.float64).reshape(f.height, -1)
        ratio = ratio_of(vel) if vel.shape[1] >= 2 else None
        if ratio is None or 0.7 <= ratio <= 1.4:
            continue
        by_pos = None
        if "position" in f.columns and f.height > 2:
            pos = np.asarray(np.stack(f["position"].to_list()), dtype=np.float64).reshape(f.height, -1)
            if pos.shape[1] >= 2:
                dt = np.diff(t).astype(np.float64)[:, None] / 1e9
                rate = np.vstack(
                    [np.diff(pos, axis=0) / np.where(dt > 0, dt, np.nan), np.full((1, pos.shape[1]), np.nan)]
                )
                by_pos = ratio_of(rate)
        if by_pos is not None and 0.7 <= by_pos <= 1.4:
            out.append(
                f"{topic}: its velocity field is not the wheels' rad/s (x {r:.4g} m it gives {ratio:.2f}x the measured "
                f"speed, {run.speed_source}), while the rate of its positions fits ({by_pos:.2f}x): the log's own "
                "convention; analyses that take speed from the wheels will be off by that factor"
            )
        else:
            out.append(
                f"the vehicle description does not fit this log: {topic} x {name}'s wheel radius {r:.4g} m gives "
                f"{ratio:.2f}x the measured speed ({run.speed_source}); give the vehicle that made it with --vehicle "
                "(a shipped name or a description FILE)"
            )
    if "/cmd_vel" in types:
        c = topic_frame(p, "/cmd_vel")["twist.linear.x"].to_numpy()
        top = float(np.nanmax(np.abs(c))) if np.isfinite(c).any() else 0.0
        if 0 < top < motion_threshold(config):
            out.append(
                f"the log commands at most {top:.3g} m/s, below {name}'s motion threshold {motion_threshold(config):g} "
                "m/s (a tenth of its top speed): the speeds compare as standing still; give the vehicle that made it "
                "with --vehicle"
            )
    return out


def link(a: Run, b: Run) -> str | None:
    """How the metadata of two runs say they belong together, or None."""
    ida, idb = a.meta.get("run_id", ""), b.meta.get("run_id", "")
    if ida and a.meta.get("replay_of") == idb:
        return f"{ida} replays {idb}"
    if idb and b.meta.get("replay_of") == ida:
        return f"{idb} replays {ida}"
    for x, y in ((a, b), (b, a)):
        twin = x.meta.get("twin", "")
        scenario = y.meta.get("scenario", "")
        if twin and (twin == y.meta.get("run_id", "") or twin == scenario or scenario.startswith(f"{twin}-s")):
            return f"{x.meta.get('run_id', x.path.stem)} names {twin} as its twin"
    return None


def same_clock(a: Run, b: Run) -> bool:
    ida, idb = a.meta.get("run_id", ""), b.meta.get("run_id", "")
    return bool((ida and b.meta.get("replay_of") == ida) or (idb and a.meta.get("replay_of") == idb))


def _grid(t: np.ndarray, v: np.ndarray, t0: int, n: int) -> np.ndarray:
    tg = t0 + np.arange(n) * (1e9 / GRID_HZ)
    return np.interp(tg, t.astype(np.float64), v, left=np.nan, right=np.nan)


def _start(t: np.ndarray, v: np.ndarray, threshold: float) -> int:
    moving = np.nonzero(np.abs(v) > threshold)[0]
    if moving.size == 0:
        raise AnalysisError(f"the run never moves (centre speed stays below {threshold:g} m/s)")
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


def _shift(x: np.ndarray, k: int) -> np.ndarray:
    if not k:
        return x
    y = np.roll(x, -k)
    if k > 0:
        y[-k:] = np.nan
    else:
        y[:-k] = np.nan
    return y


def _mean_1s(v: np.ndarray) -> np.ndarray:
    """A centred 1 s moving mean on the grid (NaN where the second holds no sample): odometry
    is quantised (a TurtleBot's /odom speed jumps by 0.02 m/s from one 20 Hz sample to the
    next), and the steady-state speed error is about the speed, not that noise."""
    k = int(GRID_HZ)
    ok = np.isfinite(v)
    num = np.convolve(np.where(ok, v, 0.0), np.ones(k), mode="same")
    den = np.convolve(ok.astype(np.float64), np.ones(k), mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, num / den, np.nan)


def _errors(a: np.ndarray, b: np.ndarray) -> Errors:
    ok = np.isfinite(a) & np.isfinite(b)
    e = a[ok] - b[ok]
    if not e.size:
        return Errors(float("nan"), float("nan"), float("nan"), float("nan"))
    return Errors(
        float(np.sqrt(np.mean(e * e))), float(np.mean(np.abs(e))), float(e[np.argmax(np.abs(e))]), _lag(a, b) / GRID_HZ
    )


def window_errors(
    heading_ref: np.ndarray,
    heading_twin: np.ndarray,
    v_ref: np.ndarray | None,
    v_twin: np.ndarray | None,
    window_steps: int,
    threshold: float,
    first: int = 0,
) -> WindowErrors:
    """Open-loop errors over consecutive windows of ``window_steps`` grid steps from ``first``:
    end-of-window heading error (deg, the twin's heading change added to the reference's heading
    at the window start) and speed ARE (%) per window (the relative error of the window's mean
    speed over its moving samples, i.e. of the distance covered: a per-sample error would measure
    the odometry's quantisation noise more than the twin); their medians and 90th percentiles."""
    heads: list[float] = []
    ares: list[float] = []
    n = heading_ref.size
    for a in range(first, n - window_steps + 1, window_steps):
        b = a + window_steps - 1
        pred = heading_ref[a] + (heading_twin[b] - heading_twin[a])
        err = pred - heading_ref[b]
        if math.isfinite(err):
            heads.append(abs(math.degrees((err + math.pi) % (2 * math.pi) - math.pi)))
        if v_ref is not None and v_twin is not None:
            r, s = v_ref[a : b + 1], v_twin[a : b + 1]
            ok = np.isfinite(r) & np.isfinite(s) & (np.abs(r) > threshold)
            if ok.sum() >= 5:  # the window's mean speed: the distance it covers
                ares.append(abs(float(np.mean(s[ok])) - float(np.mean(r[ok]))) / abs(float(np.mean(r[ok]))) * 100)
    sp = Spread.of(ares)
    return WindowErrors(
        len(heads), window_steps / GRID_HZ, Spread.of(heads), sp.median, sp.p90, len(ares), tuple(heads), tuple(ares)
    )


def _steady_are(
    gs: np.ndarray, gf: np.ndarray, tg: np.ndarray, first: int, threshold: float, config: Config, warnings: list[str]
) -> tuple[float, float]:
    """Fig. 13's speed error: the mean absolute relative error of 1 s means where both runs hold
    a steady speed above the motion threshold (from grid step ``first``), and the fraction of the
    compared span that is steady; a warning says why there is none."""
    sl = slice(first, gs.size)
    acc_s = np.abs(derivative(tg, np.nan_to_num(gs), config.analysis, config.analysis.kinematic_window))
    acc_f = np.abs(derivative(tg, np.nan_to_num(gf), config.analysis, config.analysis.kinematic_window))
    accel_lim = 0.15 * config.vehicle.v_max_mps / 2.8  # 0.15 m/s^2 for the paper's vehicle
    steady = np.isfinite(gs) & np.isfinite(gf) & (acc_s < accel_lim) & (acc_f < accel_lim) & (np.abs(gf) > threshold)
    steady[:first] = False
    are = float("nan")
    if steady.any():
        ms, mf = _mean_1s(gs), _mean_1s(gf)
        are = float(np.nanmean(np.abs(ms[steady] - mf[steady]) / np.abs(mf[steady]))) * 100
    else:
        top = float(np.nanmax(np.abs(gf[sl]))) if np.isfinite(gf[sl]).any() else 0.0
        warnings.append(
            f"no steady-state speed ARE: the run never holds a steady speed above {threshold:g} m/s (its top "
            f"speed {top:.3g} m/s; {config.drive.vehicle}'s threshold, a tenth of its top speed, capped at 0.2): "
            "give the vehicle that made the log with --vehicle"
        )
    return are, float(steady[sl].mean())


def compare(
    sim: str | Path,
    field: str | Path,
    config: Config,
    radius: float | None = None,
    *,
    window_s: float | None = None,
    strict: bool = False,
    from_ns: int | None = None,
) -> Comparison:
    """``sim`` (a twin) against ``field`` (the reference run); see the module text."""
    b = read_run(field, config, radius)
    wheels = bool(b.speed_source and b.speed_source.startswith("/tracks/state"))
    a = read_run(sim, config, radius, "wheels" if wheels else None)
    threshold = motion_threshold(config)
    warnings: list[str] = []
    how = link(a, b)
    if how is None:
        msg = (
            f"{a.path.name} and {b.path.name} are not linked by their metadata (no replay_of or twin naming the "
            "other): the comparison aligns two unrelated runs by their motion"
        )
        if strict:
            raise AnalysisError(
                f"{msg}; drop --strict to compare them anyway, or replay one with 'workbench twin replay'"
            )
        warnings.append(msg)
    on_clock = same_clock(a, b)
    s0, f0, n, alignment = _overlap(a, b, on_clock, how, threshold)
    if n < 40:
        raise AnalysisError(f"{sim} / {field}: less than 2 s of overlap to compare")
    gs, gf, hs, hf, ws, wf, k = _gridded(a, b, s0, f0, n, on_clock)
    first = 0
    if from_ns is not None:
        first = max(0, math.ceil((from_ns - f0) / 1e9 * GRID_HZ))
        if first >= n - 1:
            raise AnalysisError(f"{field}: nothing left to compare after {from_ns} ns")
    sl = slice(first, n)
    are, steady_fraction = float("nan"), 0.0
    if gs is not None and gf is not None:
        tg = (np.arange(n) / GRID_HZ * 1e9).astype(np.int64)
        are, steady_fraction = _steady_are(gs, gf, tg, first, threshold, config, warnings)
        if a.speed_source != b.speed_source:
            warnings.append(f"the speeds come from different sources: {a.speed_source} against {b.speed_source}")
    else:
        warnings.append(
            f"no speed ARE: {'the twin' if gs is None else 'the run'} has no speed source (no /odom, /tracks/state or GNSS)"
        )
    warnings += vehicle_fit(b, config, radius)
    ok_h = np.isfinite(hs[sl]) & np.isfinite(hf[sl])
    channels = _channels(a, b, (gs, gf), (hs, hf), (ws, wf), (s0, f0, n, k), sl)
    real = not b.synthetic
    windows = None
    if window_s is not None:
        steps = round(window_s * GRID_HZ)
        if steps < 2:
            raise AnalysisError(f" {window_s:g}: give at least {2 / GRID_HZ:g} s", param="window")
        windows = window_errors(hf, hs, gf, gs, steps, threshold, first)
    return Comparison(
        sim=str(sim),
        field=str(field),
        label=_label(b),
        real_reference=real,
        linked=how,
        warnings=tuple(warnings),
        start_offset_s=(f0 - s0) / 1e9,
        sim_motion_start_ns=int(s0),
        field_motion_start_ns=int(f0),
        lag_s=k / GRID_HZ,
        overlap_s=(n - first) / GRID_HZ,
        speed_source=b.speed_source,
        speed_sources=Sources(a.speed_source, b.speed_source),
        heading_sources=Sources(a.heading_source, b.heading_source),
        yaw_rate_sources=Sources(a.yaw_rate_source, b.yaw_rate_source),
        alignment=alignment,
        steady_fraction=steady_fraction,
        speed_are_pct=are if gs is not None and gf is not None else None,
        heading_max_error_deg=float(np.max(np.abs(np.degrees(hs[sl][ok_h] - hf[sl][ok_h]))))
        if ok_h.any()
        else float("nan"),
        yaw_rate_rmse_rad_s=channels["yaw_rate_rad_s"].rmse if "yaw_rate_rad_s" in channels else None,
        paper_speed_are_pct=PAPER_SPEED_ARE_PCT if real else None,
        paper_heading_max_error_deg=PAPER_HEADING_DEG if real else None,
        channels=channels,
        windows=windows,
    )


Grid = np.ndarray | None


def _gridded(
    a: Run, b: Run, s0: int, f0: int, n: int, on_clock: bool
) -> tuple[Grid, Grid, np.ndarray, np.ndarray, Grid, Grid, int]:
    """Speed, heading (from its first value) and yaw rate of twin and run on the grid, and the
    run's lag ``k`` (steps) where the clocks differ, the run's channels shifted by it."""
    gs = _grid(*a.speed, s0, n) if a.speed is not None else None
    gf = _grid(*b.speed, f0, n) if b.speed is not None else None
    hs = _grid(*a.heading, s0, n)
    hf = _grid(*b.heading, f0, n)
    hs, hf = hs - hs[np.isfinite(hs)][0], hf - hf[np.isfinite(hf)][0]
    ws = _grid(*a.yaw_rate, s0, n) if a.yaw_rate is not None else None
    wf = _grid(*b.yaw_rate, f0, n) if b.yaw_rate is not None else None
    k = 0
    if not on_clock and n > 80 and gs is not None and gf is not None:
        k = _lag(np.concatenate([gs, np.degrees(hs) / 30.0]), np.concatenate([gf, np.degrees(hf) / 30.0]))
        gf, hf = _shift(gf, k), _shift(hf, k)
        wf = _shift(wf, k) if wf is not None else None
    return gs, gf, hs, hf, ws, wf, k


def _channels(
    a: Run,
    b: Run,
    speed: tuple[Grid, Grid],
    heading: tuple[np.ndarray, np.ndarray],
    yaw_rate: tuple[Grid, Grid],
    grid: tuple[int, int, int, int],
    sl: slice,
) -> dict[str, Errors]:
    """The error of every channel both have (twin, run) over ``sl`` of the grid: speed, heading,
    yaw rate, roll and pitch."""
    (gs, gf), (hs, hf), (ws, wf) = speed, heading, yaw_rate
    channels = {"heading_deg": _errors(np.degrees(hs[sl]), np.degrees(hf[sl]))}
    if gs is not None and gf is not None:
        channels = {"speed_mps": _errors(gs[sl], gf[sl]), **channels}
    if ws is not None and wf is not None:
        channels["yaw_rate_rad_s"] = _errors(ws[sl], wf[sl])
    if a.tilt is not None and b.tilt is not None:
        channels.update(_tilt_errors(a.tilt, b.tilt, *grid, sl))
    return channels


def _label(b: Run) -> str:
    if not b.synthetic:
        return "virtual vs real"
    rig = "(a synthetic rig log)" if b.meta.get("source") == "field" else ""
    return ("self-consistency check: a simulation against a run made by a simulator " + rig).strip()


def _overlap(a: Run, b: Run, on_clock: bool, how: str | None, threshold: float) -> tuple[int, int, int, str]:
    """Where each run's compared part starts (ns), how many grid steps both have, and how they
    were aligned: on one clock from the later start, else each from its own start of motion."""
    if on_clock:
        ref_t = b.speed[0] if b.speed is not None else b.heading[0]
        twin_t = a.speed[0] if a.speed is not None else a.heading[0]
        s0 = max(int(ref_t[0]), int(twin_t[0]))
        n = int((min(int(ref_t[-1]), int(twin_t[-1])) - s0) / 1e9 * GRID_HZ) + 1
        return s0, s0, n, f"one clock ({how}): both runs on a {GRID_HZ:g} Hz grid, no lag search"
    if a.speed is None or b.speed is None:
        raise AnalysisError(
            f"{(a if a.speed is None else b).path}: no ground truth for speed (/odom, /tracks/state or /gps), "
            "and the runs share no clock to align them on"
        )
    s0, f0 = _start(*a.speed, threshold), _start(*b.speed, threshold)
    n = int(min(int(a.speed[0][-1]) - s0, int(b.speed[0][-1]) - f0) / 1e9 * GRID_HZ)
    how_aligned = (
        f"linear interpolation onto a {GRID_HZ:g} Hz grid from each run's start of motion, then the "
        "cross-correlation lag"
    )
    return s0, f0, n, how_aligned


def _tilt_errors(
    ta: tuple[np.ndarray, ...], tb: tuple[np.ndarray, ...], s0: int, f0: int, n: int, k: int, sl: slice
) -> dict[str, Errors]:
    """Roll and pitch errors (deg) of the twin against the run, the run shifted by the lag ``k``."""
    return {
        name: _errors(
            np.degrees(_grid(ta[0], ta[i], s0, n))[sl],
            np.degrees(_shift(_grid(tb[0], tb[i], f0, n), k))[sl],
        )
        for i, name in ((1, "roll_deg"), (2, "pitch_deg"))
    }


def _icr_offset(path: str | Path) -> tuple[float | None, tuple[float, float] | None, str | None]:
    """Longitudinal offset of the instantaneous centre of rotation from the centre of mass,
    x_icr = -v_y / yaw_rate on turning samples of /odom; None with the reason where it cannot
    be estimated."""
    try:
        od = topic_frame(path, "/odom")
    except AnalysisError:
        return None, None, "no /odom (lateral velocity) in the run"
    vy = od["twist.twist.linear.y"].to_numpy()
    wz = od["twist.twist.angular.z"].to_numpy()
    turn = (np.abs(wz) > 0.05) & np.isfinite(vy) & np.isfinite(wz)
    if turn.sum() < 10:
        return None, None, "fewer than 10 turning /odom samples"
    x = -vy[turn] / wz[turn]
    if np.all(x == 0):
        return None, None, "/odom reports no lateral velocity (a wheel odometry cannot see the ICR)"
    m, se = float(np.mean(x)), float(np.std(x, ddof=1) / math.sqrt(x.size))
    h = t95(x.size - 1) * se
    return m, (m - h, m + h), None


@dataclass(frozen=True)
class KinematicsFit:
    """``kinematics_fit``: yaw_rate = (v_r - v_l) / W + b fitted on a run's turning samples."""

    run: str
    icr_x_m: float | None  # the instantaneous centre of rotation ahead of the centre of mass
    icr_x_ci95_m: tuple[float, float] | None
    icr_note: str | None  # why there is no ICR estimate
    samples: int
    yaw_rate_source: str
    wheel_radius_m: float
    effective_width_m: float
    ci95_m: tuple[float, float] | None  # None: the interval includes infinity
    yaw_rate_offset_rad_s: float
    r2: float
    paper_width_m: float
    gauge_m: float
    warnings: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def kinematics_fit(path: str | Path, config: Config, radius: float | None = None) -> KinematicsFit:
    """Fit yaw_rate = (v_r - v_l) / W + b; W with its 95% confidence interval, and warnings
    where the fit is unsure or far from the vehicle."""
    r = radius if radius is not None else config.drive_wheel_radius_m
    tr = topic_frame(path, "/tracks/state")
    vel = np.asarray(np.stack(tr["velocity"].to_list()), dtype=np.float64).reshape(tr.height, -1)
    tt = tr["log_time"].to_numpy()
    imu = topic_frame(path, "/imu")
    ti = imu["log_time"].to_numpy()
    cov = imu["angular_velocity_covariance"].to_list()[0] if "angular_velocity_covariance" in imu.columns else [0.0]
    if cov and cov[0] == -1:  # the IMU does not measure rates: differentiate the heading
        yaw = np.unwrap(attitude(imu)["yaw"].to_numpy())
        wz = derivative(ti, yaw, config.analysis, config.analysis.kinematic_window)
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
    tcrit = t95(int(ok.sum()) - 2)
    lo, hi = slope - tcrit * se, slope + tcrit * se
    width = 1.0 / slope if slope else float("inf")
    ci = sorted([1.0 / hi if hi else float("inf"), 1.0 / lo if lo else float("inf")]) if lo * hi > 0 else None
    icr, icr_ci, icr_why = _icr_offset(path)
    gauge = config.vehicle.gauge_m
    warnings = []
    if ci is None:
        warnings.append("the width's 95% interval includes infinity: the yaw rate barely follows the track speeds")
    ratio = width / gauge if math.isfinite(width) else math.inf
    if not 0.5 <= ratio <= 4.0:
        warnings.append(
            f"the fitted width {width:.3g} m is {ratio:.2g} x the gauge ({gauge:g} m): likely causes are track "
            f"speeds in m/s read as rad/s (give --wheel-radius 1), a wrong wheel radius ({r:.4g} m in use), "
            "or a vehicle that does not steer by its track speeds (not skid steer)"
        )
    if float(res.rvalue**2) < 0.3:
        warnings.append(f"R^2 {float(res.rvalue**2):.2f}: the track speed difference explains little of the yaw rate")
    return KinematicsFit(
        run=str(path),
        icr_x_m=icr,
        icr_x_ci95_m=icr_ci,
        icr_note=icr_why,
        samples=int(ok.sum()),
        yaw_rate_source=rate_source,
        wheel_radius_m=r,
        effective_width_m=width,
        ci95_m=(ci[0], ci[1]) if ci is not None else None,
        yaw_rate_offset_rad_s=float(res.intercept),
        r2=float(res.rvalue**2),
        paper_width_m=config.vehicle.paper_track_width_m,
        gauge_m=gauge,
        warnings=tuple(warnings),
    )
