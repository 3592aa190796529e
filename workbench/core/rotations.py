"""Rotations, in one place: ZYX Euler angles, quaternions (x, y, z, w) and rotation matrices,
scalar and vectorised (numpy). The simulator keeps its own tuple-based versions inside its
compiled step (sims/physics.py, sims/geometry.py): they are its hot path.
"""

from __future__ import annotations

import math

import numpy as np


def matrix_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The 3x3 rotation of ZYX Euler angles (rad): R = Rz(yaw) Ry(pitch) Rx(roll)."""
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


def matrices_from_rpy(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations of ZYX Euler angles (rad, arrays): ``matrix_from_rpy`` vectorised."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        1,
    )


def quat_from_euler(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(n, 4) x, y, z, w quaternions from ZYX Euler angles (rad)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.column_stack(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotation matrices from (n, 4) x, y, z, w quaternions."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], axis=-1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], axis=-1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1),
        ],
        axis=1,
    )


def quat_from_matrices(r: np.ndarray) -> np.ndarray:
    """(n, 4) x, y, z, w from (n, 3, 3) rotation matrices (Shepperd's method, vectorised)."""
    tr = r[:, 0, 0] + r[:, 1, 1] + r[:, 2, 2]
    cand = np.stack([tr, r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.zeros((r.shape[0], 4))
    for case in range(4):
        m = k == case
        if not m.any():
            continue
        rr = r[m]
        if case == 0:
            s = np.sqrt(1.0 + tr[m]) * 2
            q[m] = np.column_stack(
                [
                    (rr[:, 2, 1] - rr[:, 1, 2]) / s,
                    (rr[:, 0, 2] - rr[:, 2, 0]) / s,
                    (rr[:, 1, 0] - rr[:, 0, 1]) / s,
                    0.25 * s,
                ]
            )
        elif case == 1:
            s = np.sqrt(1.0 + rr[:, 0, 0] - rr[:, 1, 1] - rr[:, 2, 2]) * 2
            q[m] = np.column_stack(
                [
                    0.25 * s,
                    (rr[:, 0, 1] + rr[:, 1, 0]) / s,
                    (rr[:, 0, 2] + rr[:, 2, 0]) / s,
                    (rr[:, 2, 1] - rr[:, 1, 2]) / s,
                ]
            )
        elif case == 2:
            s = np.sqrt(1.0 + rr[:, 1, 1] - rr[:, 0, 0] - rr[:, 2, 2]) * 2
            q[m] = np.column_stack(
                [
                    (rr[:, 0, 1] + rr[:, 1, 0]) / s,
                    0.25 * s,
                    (rr[:, 1, 2] + rr[:, 2, 1]) / s,
                    (rr[:, 0, 2] - rr[:, 2, 0]) / s,
                ]
            )
        else:
            s = np.sqrt(1.0 + rr[:, 2, 2] - rr[:, 0, 0] - rr[:, 1, 1]) * 2
            q[m] = np.column_stack(
                [
                    (rr[:, 0, 2] + rr[:, 2, 0]) / s,
                    (rr[:, 1, 2] + rr[:, 2, 1]) / s,
                    0.25 * s,
                    (rr[:, 1, 0] - rr[:, 0, 1]) / s,
                ]
            )
    return q


__all__ = ["matrices_from_rpy", "matrix_from_rpy", "quat_from_euler", "quat_from_matrices", "quat_to_matrix"]
