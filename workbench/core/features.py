"""The 12 inputs of the paper's networks and their 2 outputs, defined once.

Used by the data set export (``analysis.dataset``, on a run's arrays held onto the control grid)
and by a learned controller at run time (``workbench.model.policy``, one observation at a time),
so that a model sees the same numbers in training and in closed loop. One unit per quantity, in
the name: ranges in m (no echo = the group's maximum range), slope and attitude in rad (yaw
relative to the course the run started on, wrapped to [-pi, pi)), specific force in base_link in
m/s^2; the targets are drive-wheel speeds in rad/s.

Beyond the paper's 12, two optional inputs (``EXTRAS``, chosen per data set with ``dataset export
--extras``) carry the one piece of history that a window of a few seconds cannot hold: when the
last echo within the trigger distance L_T was and how far the heading has turned since. The
expert's Algorithm I acts on it (the pass phase runs ``pass_distance_m``, 2.5 m or 2.8 s at v_s,
after the turn ends, and then turns back), so without it a 2 s window after the echoes are gone
looks the same whether the expert would still drive straight or return. ``EchoMemory`` computes
them one observation at a time; ``echo_memory`` runs the same object over a run's arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np

from workbench.core.controller import Observation
from workbench.core.expert import detection_mask
from workbench.core.kinematics import wrap_angle


@dataclass(frozen=True)
class Feature:
    name: str
    unit: str
    description: str


FEATURE_INFO: tuple[Feature, ...] = (
    *(
        Feature(f"range_{g}_m", "m", f"fused range of ultrasonic group {g.upper()} (no echo: its maximum range)")
        for g in "abcde"
    ),
    Feature(
        "slope_rad",
        "rad",
        "the ground's slope the vehicle estimates from its attitude (climbing positive, downhill and cross negative)",
    ),
    Feature("roll_rad", "rad", "roll of base_link (REP-103)"),
    Feature("pitch_rad", "rad", "pitch of base_link (REP-103: nose up negative)"),
    Feature("yaw_rad", "rad", "heading relative to the course at the start of the run, wrapped to [-pi, pi)"),
    Feature("accel_x_mps2", "m/s^2", "specific force along base_link x (forward), gravity included"),
    Feature("accel_y_mps2", "m/s^2", "specific force along base_link y (left), gravity included"),
    Feature("accel_z_mps2", "m/s^2", "specific force along base_link z (up), gravity included"),
)
TARGET_INFO: tuple[Feature, ...] = (
    Feature("omega_l", "rad/s", "commanded left drive-wheel speed (the expert's)"),
    Feature("omega_r", "rad/s", "commanded right drive-wheel speed (the expert's)"),
)
EXTRA_INFO: tuple[Feature, ...] = (
    Feature(
        "since_echo_s",
        "s",
        "time since a group last read within the trigger distance L_T, at most 10 s (10 s before the first)",
    ),
    Feature("turned_since_echo_rad", "rad", "heading change since that reading, wrapped (0 before the first)"),
)
SINCE_ECHO_CAP_S = 10.0
FEATURES = tuple(f.name for f in FEATURE_INFO)
EXTRAS = tuple(f.name for f in EXTRA_INFO)
ALL_FEATURES = FEATURES + EXTRAS
YAW = FEATURES.index("yaw_rad")  # the echo memory turns from the wrapped, course-relative yaw
UNITS = tuple(f.unit for f in FEATURE_INFO)
UNIT_OF = {f.name: f.unit for f in (*FEATURE_INFO, *EXTRA_INFO)}
TARGETS = tuple(f.name for f in TARGET_INFO)


def wrap(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle, dtype=np.float64) + math.pi) % (2 * math.pi) - math.pi


@overload
def onboard_slope(roll: float, pitch: float) -> tuple[float, float]: ...
@overload
def onboard_slope(roll: np.ndarray, pitch: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
def onboard_slope(roll: np.ndarray | float, pitch: np.ndarray | float) -> tuple[np.ndarray | float, np.ndarray | float]:
    """The ground's inclination as the vehicle estimates it from its attitude filter (rad): the
    slope along its heading (climbing positive: the nose up, REP-103 pitch negative) and across
    it (the left side up positive: roll positive). The vehicle sits on the ground it measures.
    Floats in, floats out (a control step's cost); arrays otherwise."""
    if isinstance(roll, float) and isinstance(pitch, float):
        return -pitch, roll
    return -np.asarray(pitch, dtype=np.float64), np.asarray(roll, dtype=np.float64)


@overload
def signed_slope_rad(along: float, cross: float) -> float: ...
@overload
def signed_slope_rad(along: np.ndarray, cross: np.ndarray) -> np.ndarray: ...
def signed_slope_rad(along: np.ndarray | float, cross: np.ndarray | float) -> np.ndarray | float:
    """One slope with the sign Table VI gives it (``workbench.core.config.signed_slope``): the
    along component where it is the larger, climbing positive and downhill negative; else minus
    the cross component's magnitude. ``onboard_slope``'s two components keep what this merges.
    Floats in, a float out; arrays otherwise."""
    if isinstance(along, float) and isinstance(cross, float):
        return along if abs(along) >= abs(cross) else -abs(cross)
    a, c = np.asarray(along, dtype=np.float64), np.asarray(cross, dtype=np.float64)
    return np.where(np.abs(a) >= np.abs(c), a, -np.abs(c))


def feature_matrix(
    ranges: np.ndarray,
    max_ranges: tuple[float, ...],
    slope_rad: np.ndarray,
    roll: np.ndarray,
    pitch: np.ndarray,
    yaw_rel: np.ndarray,
    accel: np.ndarray,
) -> np.ndarray:
    """``(n, 12)`` features in ``FEATURES`` order from arrays of ``n`` samples: ranges ``(n, 5)``
    in m (inf or NaN: no echo), slope, roll, pitch and yaw relative to the course in rad, specific
    force ``(n, 3)`` in m/s^2."""
    r = np.asarray(ranges, dtype=np.float64).reshape(-1, 5)
    caps = np.asarray(max_ranges, dtype=np.float64)[None, :]
    r = np.where(np.isfinite(r), r, caps)
    n = r.shape[0]
    cols = [np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)) for v in (slope_rad, roll, pitch)]
    a = np.asarray(accel, dtype=np.float64).reshape(-1, 3)
    return np.column_stack([r, *cols, wrap(np.broadcast_to(np.asarray(yaw_rel, dtype=np.float64), (n,))), a])


def observation_features(obs: Observation, course: float, max_ranges: tuple[float, ...]) -> np.ndarray:
    """The 12 features of one observation at run time (``(12,)``), as ``feature_matrix`` makes them."""
    return feature_matrix(
        np.asarray(obs.ranges, dtype=np.float64),
        max_ranges,
        np.asarray(math.radians(obs.slope_deg)),
        np.asarray(obs.roll),
        np.asarray(obs.pitch),
        np.asarray(obs.yaw - course),
        np.asarray(obs.accel, dtype=np.float64),
    )[0]


class EchoMemory:
    """``EXTRAS`` of one run, one observation at a time (time in ns, yaw in rad, ranges in m)."""

    def __init__(self, trigger_distance_m: float) -> None:
        self.trigger = float(trigger_distance_m)
        self.reset()

    def reset(self) -> None:
        self.t_echo: int | None = None
        self.yaw_echo = 0.0

    def update(self, t_ns: int, ranges: np.ndarray | tuple[float, ...], yaw: float) -> tuple[float, float]:
        if detection_mask(list(ranges), self.trigger):  # the expert's own test: NaN and inf never detect
            self.t_echo, self.yaw_echo = int(t_ns), float(yaw)
        if self.t_echo is None:
            return SINCE_ECHO_CAP_S, 0.0
        return min(SINCE_ECHO_CAP_S, (int(t_ns) - self.t_echo) / 1e9), wrap_angle(float(yaw) - self.yaw_echo)


def echo_memory(t_ns: np.ndarray, ranges: np.ndarray, yaw: np.ndarray, trigger_distance_m: float) -> np.ndarray:
    """``(n, 2)`` ``EXTRAS`` over a run's samples in time order, as ``EchoMemory`` gives them at run time."""
    mem = EchoMemory(trigger_distance_m)
    r = np.asarray(ranges, dtype=np.float64).reshape(-1, 5)
    rows = [mem.update(int(t), row, float(y)) for t, row, y in zip(t_ns, r, yaw, strict=True)]
    return np.array(rows, dtype=np.float64).reshape(-1, 2)


class FeatureStream:
    """The features ``names`` (any of ``ALL_FEATURES``, in that order) of a run's observations, one
    step at a time: what a learned controller and DAgger's shadow labelling feed a model."""

    def __init__(self, names: list[str] | tuple[str, ...], max_ranges: tuple[float, ...], trigger_distance_m: float):
        unknown = [f for f in names if f not in ALL_FEATURES]
        if unknown:
            raise ValueError(f"unknown features {unknown} (known: {', '.join(ALL_FEATURES)})")
        self.order = [ALL_FEATURES.index(f) for f in names]
        self.max_ranges = max_ranges
        self.memory = EchoMemory(trigger_distance_m)
        self.course = 0.0

    def reset(self, course: float) -> None:
        self.course = course
        self.memory.reset()

    def row(self, obs: Observation) -> np.ndarray:
        base = observation_features(obs, self.course, self.max_ranges)
        extra = self.memory.update(obs.t_ns, obs.ranges, float(base[YAW]))
        return np.concatenate([base, np.asarray(extra)])[self.order]
