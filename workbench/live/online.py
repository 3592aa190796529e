"""The DSE computed as the IMU samples arrive, and its alarms.

Angular accelerations come from the analysis's own differentiator, a Savitzky-Golay slope over
``[analysis] derivative_window_s`` (0.04 s: 5 samples at 100 Hz, 11 at 250 Hz, from the stream's
measured period) of order ``savgol_order``, evaluated at the middle of the newest window: at
100 Hz the value for sample k is known once sample k + 2 has arrived, a lag of half the window
(20 ms), reported in every alarm and in the report. The online DSE of a
recording is therefore the offline one, sample for sample, where the samples are evenly spaced
(a window with a gap of more than ``gap_factor`` periods is skipped, as the analysis skips it).
Weights, limits and the axis mapping are the analysis's (``[stability]``). The slope factor is off by default, as in the analysis; a live stream has no
terrain truth, so a literal slope factor uses the slope from the attitude's pitch and roll.

Alarms: level 1 (warning) when the DSE passes 80% of the critical value, level 2 (critical) at
100%; a level clears when the DSE falls back below 90% of its threshold (hysteresis, so a noisy
DSE near a threshold does not chatter). Every change is one /stability/alarm message.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from workbench.core import stability
from workbench.core.config import Config
from workbench.core.frames import rpy_of_quat
from workbench.core.stats import savgol_weights

LEVELS = ("clear", "warning", "critical")
WARN, CLEAR = 0.8, 0.9


@dataclass
class OnlineStability:
    cfg: Config
    hist: deque[tuple[int, dict[str, Any]]] = field(default_factory=deque)
    level: int = 0
    dse_max: float = 0.0
    last: float = 0.0
    raised: dict[str, int] = field(default_factory=lambda: {"warning": 0, "critical": 0})
    lag_s: float = 0.0
    _coeffs: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)

    def _weights(self, window: int, dt_ns: int) -> np.ndarray:
        c = self._coeffs.get((window, dt_ns))
        if c is None:
            c = savgol_weights(window, self.cfg.analysis.savgol_order, dt_ns / 1e9)[window // 2]
            self._coeffs[(window, dt_ns)] = c
        return c

    def update(self, t_ns: int, imu: dict[str, Any]) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
        """The /stability message of the sample half a window before this one (None until a full,
        gap-free window has arrived), and an alarm message when the level changes. The window's
        samples follow from ``derivative_window_s`` and the stream's median period."""
        self.hist.append((t_ns, imu))
        recent = np.array([h[0] for h in list(self.hist)[-9:]], dtype=np.int64)
        if recent.size < 3:
            return None, None
        dt = int(np.median(np.diff(recent)))
        win = self.cfg.analysis.window_samples(dt / 1e9)
        while len(self.hist) > win:
            self.hist.popleft()
        if len(self.hist) < win:
            return None, None
        t = np.array([h[0] for h in self.hist], dtype=np.int64)
        d = np.diff(t)
        if dt <= 0 or d.max() > self.cfg.analysis.gap_factor * dt:
            return None, None
        gyro = np.array([[float(h[1].get(f"angular_velocity.{k}", 0.0)) for k in "xyz"] for h in self.hist])
        alpha = (self._weights(win, int(np.median(d))) @ gyro)[None, :]
        t_mid, mid = self.hist[win // 2]
        self.lag_s = (t_ns - t_mid) / 1e9
        return self._judge(t_mid, mid, alpha)

    def _judge(self, t_ns: int, imu: dict[str, Any], alpha: np.ndarray) -> tuple[dict[str, Any], dict[str, Any] | None]:
        st = self.cfg.stability
        a = np.array([[float(imu.get(f"linear_acceleration.{k}", 0.0)) for k in "xyzw"[:3]]])
        slope = 0.0
        if st.slope_factor == "literal":
            q = (float(imu.get(f"orientation.{k}", 0.0 if k != "w" else 1.0)) for k in "xyzw")
            roll, pitch, _ = rpy_of_quat(*q)
            slope = math.degrees(max(abs(roll), abs(pitch)))
        j = stability.judge(a, alpha, slope, st, self.cfg.vehicle)
        dse = float(j.dse[0])
        self.last = dse
        self.dse_max = max(self.dse_max, dse)
        msg = {
            "header.frame_id": "base_link",
            "header.stamp": t_ns,
            "dse": dse,
            "terms": j.terms[0].tolist(),
            "slope_deg": slope if st.slope_factor == "literal" else math.nan,  # no terrain truth live
            "slope_factor": float(j.factor[0]),
            "exceeded": bool(j.exceeded[0]),
            **{
                f"over_{n}": bool(j.over[0, k])
                for k, n in enumerate(("a_x", "a_y", "a_z", "a_rx", "a_ry", "a_rz", "beta"))
            },
        }
        crit = st.dse_critical
        level = self.level
        if dse >= crit:
            level = 2
        elif dse >= WARN * crit:
            level = max(1, level if dse >= CLEAR * crit else 1)
        elif level and dse < CLEAR * (WARN * crit if level == 1 else crit):
            level = 0 if dse < CLEAR * WARN * crit else 1
        if level == 2 and dse < CLEAR * crit:
            level = 1 if dse >= CLEAR * WARN * crit else 0
        if level == self.level:
            return msg, None
        up = level > self.level
        self.level = level
        if up:
            self.raised[LEVELS[level]] += 1
        text = (
            f"DSE {dse:.2f} passed {int(100 * (WARN if level == 1 else 1.0))}% of critical {crit:.2f}"
            if up
            else f"DSE {dse:.2f} back below {LEVELS[level + 1]}: now {LEVELS[level]}"
        )
        alarm = {
            "header.frame_id": "base_link",
            "header.stamp": t_ns,
            "level": level,
            "dse": dse,
            "fraction": dse / crit,
            "lag_s": self.lag_s,
            "text": text,
        }
        return msg, alarm
