"""The dynamic stability index (paper Eq. 5) and the Table II limits, as formulas on numpy arrays.

DSE(t) = f(beta) * sum_k w_k |c_k(t)|, with the six channels c_k in the paper's order
(a_x lateral, a_y forward, a_z vertical in g; a_rx yaw, a_ry roll, a_rz pitch angular
acceleration in rad/s^2) taken from base_link through ``StabilityConfig.channel_map``.
f(beta) = 1 by default ("off", docs/spec.md section 4) or beta / beta_max ("literal" Eq. 5).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from workbench.core.config import DSE_CHANNELS, G, StabilityConfig, VehicleConfig

_AXIS = {"x": 0, "y": 1, "z": 2}
Vec3 = tuple[float, float, float]


def channels(accel: np.ndarray, alpha: np.ndarray, cfg: StabilityConfig) -> np.ndarray:
    """The six DSE channels (n, 6), signed, in the paper's order and units (g, rad/s^2).

    ``accel`` is specific force in base_link (n, 3) in m/s^2; ``alpha`` angular acceleration in
    base_link (n, 3) in rad/s^2.
    """
    accel = np.atleast_2d(np.asarray(accel, dtype=np.float64))
    alpha = np.atleast_2d(np.asarray(alpha, dtype=np.float64))
    out = np.empty((accel.shape[0], 6))
    for k, src in enumerate(cfg.channel_map):
        kind, axis = src.split("_")
        out[:, k] = accel[:, _AXIS[axis]] / G if kind == "accel" else alpha[:, _AXIS[axis]]
    return out


def slope_factor(slope_deg: np.ndarray | float, cfg: StabilityConfig, vehicle: VehicleConfig) -> np.ndarray:
    """1 when the factor is off; |beta| / beta_max (Table III's 30 deg) when literal."""
    s = np.abs(np.asarray(slope_deg, dtype=np.float64))
    if cfg.slope_factor == "off":
        return np.ones_like(s)
    return s / vehicle.max_climb_deg


def dse(ch: np.ndarray, slope_deg: np.ndarray | float, cfg: StabilityConfig, vehicle: VehicleConfig) -> np.ndarray:
    """Eq. (5) per sample from the six channels (n, 6)."""
    terms = np.abs(np.atleast_2d(ch))
    return slope_factor(slope_deg, cfg, vehicle) * (terms @ np.asarray(cfg.weights))


@dataclass(frozen=True)
class Judgement:
    dse: np.ndarray  # (n,)
    terms: np.ndarray  # (n, 6) absolute channel values
    factor: np.ndarray  # (n,)
    exceeded: np.ndarray  # (n,) bool, DSE above the critical value
    over: np.ndarray  # (n, 7) bool: a_x, a_y, a_z, a_rx, a_ry, a_rz, beta over their Table II limits


def judge(
    accel: np.ndarray,
    alpha: np.ndarray,
    slope_deg: np.ndarray | float,
    cfg: StabilityConfig,
    vehicle: VehicleConfig,
) -> Judgement:
    """DSE and one flag per Table II limit for every sample."""
    ch = channels(accel, alpha, cfg)
    terms = np.abs(ch)
    factor = np.broadcast_to(slope_factor(slope_deg, cfg, vehicle), (terms.shape[0],)).copy()
    value = factor * (terms @ np.asarray(cfg.weights))
    slope = np.broadcast_to(np.abs(np.asarray(slope_deg, dtype=np.float64)), (terms.shape[0],))
    over = np.column_stack([terms > np.asarray(cfg.limits), slope > cfg.beta_max_deg])
    return Judgement(value, terms, factor, value > cfg.dse_critical, over)


def dse_sampler(cfg: StabilityConfig, vehicle: VehicleConfig) -> Callable[[Vec3, Vec3, float], float]:
    """Eq. (5) for one sample in plain Python (the simulators' online judgment): a function of
    (specific force, angular acceleration, slope in degrees) with the channel mapping read once."""
    terms = tuple(
        (w, _AXIS[src[-1]], src[0] == "a" and src[1] == "c")
        for w, src in zip(cfg.weights, cfg.channel_map, strict=True)
    )
    literal = cfg.slope_factor == "literal"
    max_climb = vehicle.max_climb_deg

    def sample(accel: Vec3, alpha: Vec3, slope_deg: float) -> float:
        total = 0.0
        for w, axis, is_accel in terms:
            total += w * (abs(accel[axis]) / G if is_accel else abs(alpha[axis]))
        if literal:
            total *= abs(slope_deg) / max_climb
        return total

    return sample


def dse_sample(accel: Vec3, alpha: Vec3, slope_deg: float, cfg: StabilityConfig, vehicle: VehicleConfig) -> float:
    """Eq. (5) for one sample (``dse_sampler`` for a single call)."""
    return dse_sampler(cfg, vehicle)(accel, alpha, slope_deg)


def slope_of(times_s: list[float], values: list[float]) -> float:
    """Least-squares slope of values against times (0 for fewer than two distinct times)."""
    n = len(times_s)
    if n < 2:
        return 0.0
    mt = sum(times_s) / n
    mv = sum(values) / n
    den = sum((t - mt) ** 2 for t in times_s)
    if den <= 0:
        return 0.0
    return sum((t - mt) * (v - mv) for t, v in zip(times_s, values, strict=True)) / den


def slopes_of(times_s: list[float], columns: list[list[float]]) -> tuple[float, ...]:
    """``slope_of`` for several value columns over the same times (one pass over the times)."""
    n = len(times_s)
    if n < 2:
        return tuple(0.0 for _ in columns)
    mt = sum(times_s) / n
    dt = [t - mt for t in times_s]
    den = sum(d * d for d in dt)
    if den <= 0:
        return tuple(0.0 for _ in columns)
    return tuple(sum(d * v for d, v in zip(dt, col, strict=True)) / den for col in columns)


def limits_table(cfg: StabilityConfig) -> list[dict[str, object]]:
    """Table II as rows (indicator, limit, unit, weight), then the critical DSE."""
    units = ("g", "g", "g", "rad/s^2", "rad/s^2", "rad/s^2")
    meaning = (
        "lateral acceleration",
        "forward acceleration",
        "vertical acceleration",
        "heading (yaw) angular acceleration",
        "roll angular acceleration",
        "pitch angular acceleration",
    )
    rows: list[dict[str, object]] = [
        {
            "indicator": name,
            "meaning": meaning[k],
            "limit": cfg.limits[k],
            "unit": units[k],
            "weight": cfg.weights[k],
            "source": cfg.channel_map[k],
        }
        for k, name in enumerate(DSE_CHANNELS)
    ]
    rows.append(
        {
            "indicator": "beta",
            "meaning": "slope angle",
            "limit": cfg.beta_max_deg,
            "unit": "deg",
            "weight": None,
            "source": "slope",
        }
    )
    rows.append(
        {
            "indicator": "DSE",
            "meaning": "critical value (weighted sum of the limits)",
            "limit": cfg.dse_critical,
            "unit": "",
            "weight": None,
            "source": "Eq. 5",
        }
    )
    return rows


def angular_acceleration(t_ns: np.ndarray, gyro: np.ndarray, half_window: int = 2) -> np.ndarray:
    """Angular acceleration (n, 3) from gyro samples: local least-squares slope over 2k+1 samples.

    A first-order Savitzky-Golay derivative on the samples' own times (times are taken relative
    to each window's centre, so long runs keep full precision); at the ends the window holds the
    samples that exist. The analysis layer adds gap handling on top of this.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    w = np.asarray(gyro, dtype=np.float64).reshape(t_ns.size, -1)
    n = t_ns.size
    out = np.zeros_like(w)
    if n < 2:
        return out
    idx = np.arange(n)
    s1 = np.zeros(n)
    st = np.zeros(n)
    stt = np.zeros(n)
    sy = np.zeros_like(w)
    sty = np.zeros_like(w)
    for d in range(-half_window, half_window + 1):
        j = idx + d
        ok = (j >= 0) & (j < n)
        jc = np.clip(j, 0, n - 1)
        dt = np.where(ok, (t_ns[jc] - t_ns) / 1e9, 0.0)
        m = ok.astype(np.float64)
        s1 += m
        st += dt
        stt += dt * dt
        sy += m[:, None] * w[jc]
        sty += dt[:, None] * w[jc]
    den = s1 * stt - st * st
    safe = np.where(den > 0, den, 1.0)
    out = np.where((den > 0)[:, None], (s1[:, None] * sty - st[:, None] * sy) / safe[:, None], 0.0)
    return out
