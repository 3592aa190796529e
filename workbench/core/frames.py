"""Coordinate frames of a run as ROS names them (REP-103, REP-105), and their transforms.

``map -> odom -> base_link`` on /tf (odom -> base_link moving, map -> odom static for simulated
runs, whose ground truth is the odom frame), and /tf_static from base_link to every sensor:
``imu_link`` and the five sonar groups ``sonar_a`` .. ``sonar_e`` (x along the beam, as
sensor_msgs/Range requires), all from the sensor layout in the configuration. Written as
tf2_msgs/TFMessage columns for the MCAP writer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.core.config import GROUPS, Config
from workbench.core.errors import ContractError

MAP, ODOM, BASE = "map", "odom", "base_link"
IMU_FRAME = "imu_link"
SONAR_FRAMES = tuple(f"sonar_{g}" for g in GROUPS)
# rosbag2's offered QoS of a recorded topic (Jazzy's YAML), as channel metadata: latched for /tf_static.
_QOS = (
    "- history: unknown\n  depth: 0\n  reliability: reliable\n  durability: {durability}\n"
    "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  liveliness: automatic\n"
    "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
    "  avoid_ros_namespace_conventions: false"
)


def qos_profile(topic: str) -> str:
    """The ``offered_qos_profiles`` channel metadata rosbag2 writes for ``topic``."""
    return _QOS.format(durability="transient_local" if topic == "/tf_static" else "volatile")


@dataclass(frozen=True)
class Transform:
    parent: str
    child: str
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]  # x, y, z, w


def quat_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """x, y, z, w of the ZYX rotation (radians)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def rpy_of_quat(qx: float, qy: float, qz: float, qw: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw (radians, ZYX) of a unit quaternion: the inverse of ``quat_rpy``."""
    roll = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (qw * qy - qz * qx))))
    yaw = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return roll, pitch, yaw


def sensor_transforms(cfg: Config) -> list[Transform]:
    """base_link -> imu_link and base_link -> sonar_a..e from the configured sensor layout."""
    imu = cfg.sensors.imu
    out = [
        Transform(
            BASE,
            IMU_FRAME,
            (imu.x_m, imu.y_m, imu.z_m),
            quat_rpy(*(math.radians(a) for a in (imu.roll_deg, imu.pitch_deg, imu.yaw_deg))),
        )
    ]
    for frame, grp in zip(SONAR_FRAMES, cfg.sensors.sonar.groups(), strict=True):
        out.append(Transform(BASE, frame, (grp.x_m, grp.y_m, grp.z_m), quat_rpy(0.0, 0.0, math.radians(grp.yaw_deg))))
    return out


def static_transforms(cfg: Config, with_map: bool = True) -> list[Transform]:
    """Every static transform of a simulated run: map -> odom (identity) and the sensors."""
    base = [Transform(MAP, ODOM, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))] if with_map else []
    return base + sensor_transforms(cfg)


def tf_columns(transforms: list[Transform], t_ns: int) -> dict[str, Any]:
    """One tf2_msgs/TFMessage holding ``transforms``, stamped ``t_ns``, as writer columns."""
    cols: dict[str, Any] = {}
    for i, tr in enumerate(transforms):
        p = f"transforms.{i}."
        cols[p + "header.stamp"] = np.array([t_ns], dtype=np.int64)
        cols[p + "header.frame_id"] = tr.parent
        cols[p + "child_frame_id"] = tr.child
        for a, v in zip("xyz", tr.xyz, strict=True):
            cols[p + f"transform.translation.{a}"] = np.array([v])
        for a, v in zip("xyzw", tr.quat, strict=True):
            cols[p + f"transform.rotation.{a}"] = np.array([v])
    return cols


def parse_static(table: dict[str, Any], where: str) -> list[Transform]:
    """Transforms given as a table (``[static_tf.<child>]`` with parent, xyz, rpy_deg)."""
    out = []
    for child, spec in table.items():
        w = f"{where}.{child}"
        if not isinstance(spec, dict) or set(spec) - {"parent", "xyz", "rpy_deg"}:
            raise ContractError(f'{w}: give parent = "base_link", xyz = [x, y, z] (m), rpy_deg = [r, p, y]')
        parent = spec.get("parent", BASE)
        xyz = spec.get("xyz", [0.0, 0.0, 0.0])
        rpy = spec.get("rpy_deg", [0.0, 0.0, 0.0])
        ok = (
            isinstance(parent, str)
            and parent
            and all(
                isinstance(v, list)
                and len(v) == 3
                and all(isinstance(x, int | float) and math.isfinite(x) and abs(x) <= 1e4 for x in v)
                for v in (xyz, rpy)
            )
        )
        if not ok:
            raise ContractError(f"{w}: parent must be a frame name, xyz and rpy_deg three finite numbers each")
        x, y, z = (float(v) for v in xyz)
        out.append(Transform(parent, child, (x, y, z), quat_rpy(*(math.radians(float(a)) for a in rpy))))
    return out


EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius


def enu_of(lat_deg: np.ndarray, lon_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """East and north (m) of fixes on a local tangent plane at the first fix (equirectangular:
    well under a centimetre of error over a few kilometres)."""
    lat0 = math.radians(float(lat_deg[0]))
    east = np.radians(lon_deg - lon_deg[0]) * EARTH_RADIUS_M * math.cos(lat0)
    north = np.radians(lat_deg - lat_deg[0]) * EARTH_RADIUS_M
    return east, north


def yaw_of_quats(x: np.ndarray, y: np.ndarray, z: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Yaw (rad, ZYX) of arrays of quaternion components: ``rpy_of_quat``'s yaw, vectorised."""
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def valid_fixes(lat_deg: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """Which GNSS fixes are positions: finite, in range, and not the 0/0 a receiver without a fix sends."""
    with np.errstate(invalid="ignore"):
        return (
            np.isfinite(lat_deg)
            & np.isfinite(lon_deg)
            & (np.abs(lat_deg) <= 90)
            & (np.abs(lon_deg) <= 180)
            & ((lat_deg != 0) | (lon_deg != 0))
        )
