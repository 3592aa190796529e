"""How commands become motion: the drive's actuator model and its body kinematics, one place
for the kinematic backend, replay and the twin fit.

Per step of ``dt`` seconds, each wheel (track) goes from its speed ``w`` towards the commanded
one: ``target = clip(gain * command, +-w_max)``; with a first-order lag ``lag_s`` it covers the
fraction ``1 - exp(-dt / lag_s)`` of the way (all of it without lag), and never more than the
rate limit ``dw_max * dt``. The body then moves by Eq. (1) through the effective width, with a
longitudinal slip: ``v = (1 - slip) r (w_l + w_r) / 2``, ``yaw rate = (1 - slip) r (w_r - w_l) / W``.
With the defaults (no lag, unit gain, no slip) this is the paper's kinematic model with the
drive's speed and acceleration limits, operation for operation as the kinematic backend ran it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from workbench.core.config import Config, config_from_dict
from workbench.core.errors import ConfigError
from workbench.core.motor import drive_accel_bound

# The parameters a fit may change, with the config key each one lives under.
PARAMS = {
    "lag_s": "drive.lag_s",
    "gain": "drive.gain",
    "slip": "drive.slip",
    "effective_track_width_m": "vehicle.effective_track_width_m",
}
BOUNDS = {"lag_s": (0.0, 2.0), "gain": (0.2, 3.0), "slip": (0.0, 0.9), "effective_track_width_m": (0.02, 50.0)}


@dataclass(frozen=True)
class Drive:
    radius: float  # m
    width: float  # m, effective width of Eq. (1)
    w_max: float  # rad/s
    dw_max: float  # rad/s per second
    gain: float = 1.0
    lag_s: float = 0.0
    slip: float = 0.0

    @classmethod
    def of(cls, cfg: Config) -> Drive:
        r = cfg.drive_wheel_radius_m
        return cls(
            radius=r,
            width=cfg.vehicle.kinematic_track_width_m,
            w_max=cfg.vehicle.v_max_mps / r,
            dw_max=drive_accel_bound(cfg) / r,
            gain=cfg.drive.gain,
            lag_s=cfg.drive.lag_s,
            slip=cfg.drive.slip,
        )

    def with_params(self, values: dict[str, float]) -> Drive:
        changes: dict[str, float] = {}
        for k, v in values.items():
            if k not in PARAMS:
                raise ConfigError(f"unknown drive parameter {k!r}; known: {', '.join(PARAMS)}")
            changes["width" if k == "effective_track_width_m" else k] = float(v)
        return replace(self, **changes)

    def params(self) -> dict[str, float]:
        return {"lag_s": self.lag_s, "gain": self.gain, "slip": self.slip, "effective_track_width_m": self.width}

    def step(self, w: float, command: float, dt: float) -> float:
        """One wheel's speed after ``dt`` towards ``command`` (scalar; see the module text)."""
        target = max(-self.w_max, min(self.w_max, self.gain * command))
        change = target - w if self.lag_s <= 0.0 else (target - w) * (1.0 - math.exp(-dt / self.lag_s))
        dw = self.dw_max * dt
        return w + max(-dw, min(dw, change))

    def motion(self, wl: float, wr: float) -> tuple[float, float]:
        """Centre speed (m/s) and yaw rate (rad/s) of the body for wheel speeds (rad/s)."""
        v_l, v_r = wl * self.radius, wr * self.radius
        keep = 1.0 - self.slip
        return keep * (0.5 * (v_l + v_r)), keep * ((v_r - v_l) / self.width)

    def wheel_history(self, t_ns: np.ndarray, cmd: np.ndarray, w0: tuple[float, float], dt: float) -> np.ndarray:
        """Wheel speeds ``(n, 2)`` at the step times ``t_ns`` (spaced ``dt`` apart), each step
        driven by the command ``cmd[k]`` held from the step before (what the backend does)."""
        n = t_ns.size
        out = np.empty((n, 2))
        wl, wr = float(w0[0]), float(w0[1])
        cl, cr = cmd[:, 0].tolist(), cmd[:, 1].tolist()
        step = self.step
        for k in range(n):
            out[k, 0], out[k, 1] = wl, wr
            wl, wr = step(wl, cl[k], dt), step(wr, cr[k], dt)
        return out

    def body(self, wheels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``motion`` over arrays of wheel speeds ``(n, 2)``."""
        v_l, v_r = wheels[:, 0] * self.radius, wheels[:, 1] * self.radius
        keep = 1.0 - self.slip
        return keep * (0.5 * (v_l + v_r)), keep * ((v_r - v_l) / self.width)


def twist_to_wheels(v: np.ndarray, yaw_rate: np.ndarray, radius: float, separation: float) -> np.ndarray:
    """The wheel speeds (rad/s, ``(n, 2)``) a vehicle's controller sets for a commanded
    centre speed and yaw rate (the inverse of Eq. (1) with its own separation)."""
    half = 0.5 * np.asarray(yaw_rate, dtype=np.float64) * separation
    v = np.asarray(v, dtype=np.float64)
    return np.column_stack([(v - half) / radius, (v + half) / radius])


def apply_params(cfg: Config, values: dict[str, float]) -> Config:
    """``cfg`` with fitted drive parameters in their config sections."""
    table: dict[str, Any] = {}
    for k, v in values.items():
        if k not in PARAMS:
            raise ConfigError(f"unknown drive parameter {k!r}; known: {', '.join(PARAMS)}")
        section, key = PARAMS[k].split(".")
        table.setdefault(section, {})[key] = float(v)
    return config_from_dict(table, cfg)
