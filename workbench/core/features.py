"""The 12 inputs of the paper's networks and their 2 outputs, defined once.

Used by the data set export (``analysis.dataset``, on a run's arrays held onto the control grid)
and by a learned controller at run time (``workbench.model.policy``, one observation at a time),
so that a model sees the same numbers in training and in closed loop. One unit per quantity, in
the name: ranges in m (no echo = the group's maximum range), slope and attitude in rad (yaw
relative to the course the run started on, wrapped to [-pi, pi)), specific force in base_link in
m/s^2; the targets are drive-wheel speeds in rad/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.core.controller import Observation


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
    Feature("slope_rad", "rad", "slope the run is on (climbing positive, downhill negative)"),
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
FEATURES = tuple(f.name for f in FEATURE_INFO)
UNITS = tuple(f.unit for f in FEATURE_INFO)
TARGETS = tuple(f.name for f in TARGET_INFO)


def wrap(angle: np.ndarray) -> np.ndarray:
    return (np.asarray(angle, dtype=np.float64) + math.pi) % (2 * math.pi) - math.pi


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
