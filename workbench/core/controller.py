"""The ``Controller`` interface: what the expert, a trained model and the simulator all speak."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

INF = math.inf


@dataclass(frozen=True)
class Observation:
    """What a controller sees at one control step (SI units, base_link, REP-103)."""

    t_ns: int
    ranges: tuple[float, float, float, float, float]  # fused group ranges A..E, m; inf = no echo
    roll: float = 0.0  # rad
    pitch: float = 0.0  # rad
    yaw: float = 0.0  # rad, heading
    slope_deg: float = 0.0  # climbing angle of the ground under the vehicle
    accel: tuple[float, float, float] = (0.0, 0.0, 9.80665)  # specific force, m/s^2
    gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s
    wheel_speeds: tuple[float, float] = (0.0, 0.0)  # measured drive-wheel speeds, rad/s
    dse: float = 0.0  # latest dynamic stability index


@dataclass(frozen=True)
class Decision:
    """What the expert decided at a step (logged on /expert/decision)."""

    condition: int  # 0 = clear, 1..15 = Table I
    group_mask: int  # bit 0 = group A
    theta_m_deg: float
    phase: str  # cruise | avoid | pass | return
    heading_target_deg: float
    speed_scale: float = 1.0


@dataclass(frozen=True)
class TrackCommand:
    omega_l: float  # left drive-wheel speed, rad/s
    omega_r: float  # right drive-wheel speed, rad/s
    decision: Decision | None = field(default=None)


class Controller(Protocol):
    """A closed-loop driver: the expert of Table I / Algorithm I, or a learned model."""

    def reset(self, initial_heading: float) -> None:
        """Start a new episode; ``initial_heading`` (rad) is the course to keep and return to."""

    def step(self, obs: Observation) -> TrackCommand:
        """One control step: observation in, drive-wheel speeds out."""
        ...
