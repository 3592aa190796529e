"""MAVLink messages as contract messages: what a Rover or PX4 vehicle sends, in REP-103 and SI.

MAVLink's body frame is FRD (x forward, y right, z down) and its world NED; base_link is FLU and
the world ENU, so y and z of every body vector change sign, and a yaw from north clockwise
becomes one from east anticlockwise. Scaling: HIGHRES_IMU is already in m/s^2 and rad/s;
SCALED_IMU(2/3) is in mG and mrad/s; RAW_IMU is in sensor counts, taken here with ArduPilot's
scaling (which reports mG and mrad/s too) unless ``[live]`` gives other scales.

- HIGHRES_IMU / SCALED_IMU / SCALED_IMU2 / SCALED_IMU3 / RAW_IMU -> /imu (with the latest
  ATTITUDE's orientation; ``orientation_covariance[0] = -1`` until one has arrived)
- DISTANCE_SENSOR -> /sonar/a..e by sensor id (``[live] sonar_ids``) or, failing that, by the
  orientation nearest each group's yaw; a reading at or beyond max_distance is "no echo" (+inf)
- WHEEL_DISTANCE -> /tracks/state (speeds from the distance between messages, rad/s through the
  wheel radius); SERVO_OUTPUT_RAW -> /tracks/cmd (``[live]`` PWM channels, 1500 us = 0)
- GLOBAL_POSITION_INT -> /gps
Every other message type is counted by name (the report lists it) and not written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from workbench.core.config import Config, G
from workbench.core.frames import quat_rpy

MG = G / 1000.0  # m/s^2 per mG


@dataclass(frozen=True)
class LiveMap:
    """How MAVLink fields reach the contract (``[live]`` in a config file, else these)."""

    sonar_ids: tuple[int, ...] = (0, 1, 2, 3, 4)  # DISTANCE_SENSOR id of groups A..E
    left_servo: int = 1  # SERVO_OUTPUT_RAW channel of the left track (servo1_raw)
    right_servo: int = 3  # ArduPilot Rover skid steering: throttle left on 1, right on 3
    pwm_full_us: float = 500.0  # PWM offset from 1500 us that means full speed
    raw_accel_scale: float = MG  # m/s^2 per RAW_IMU count
    raw_gyro_scale: float = 1e-3  # rad/s per RAW_IMU count


@dataclass
class Mapper:
    cfg: Config
    live: LiveMap = field(default_factory=LiveMap)
    attitude: tuple[float, float, float, float] | None = None  # x, y, z, w (ENU from FLU)
    wheels: tuple[int, list[float]] | None = None  # last WHEEL_DISTANCE (time_usec, distances)
    unmapped: dict[str, int] = field(default_factory=dict)

    def boot_ns(self, msg: Any) -> int | None:
        """The vehicle's boot clock time of a message (ns), where it carries one."""
        usec = getattr(msg, "time_usec", None)
        if usec:
            return int(usec) * 1000
        ms = getattr(msg, "time_boot_ms", None)
        if ms is not None:
            return int(ms) * 1_000_000
        return None

    def check(self, msg: Any) -> str | None:
        """Why a message's values cannot be used (a non-finite or out-of-range field), or None.
        A message that fails is quarantined with this reason, never converted."""
        kind = msg.get_type()
        limits = VALUE_LIMITS.get(kind)
        if limits is None:
            return None
        for name, bound in limits.items():
            v = getattr(msg, name, None)
            if v is None:
                continue
            try:
                x = float(v)
            except (TypeError, ValueError):
                return f"{name} is not a number"
            if not math.isfinite(x):
                return f"non-finite {name} ({x})"
            if abs(x) > bound:
                return f"{name} out of range ({x:g}, |{name}| <= {bound:g})"
        return None

    def convert(self, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        """The contract messages (topic, flat fields) for one MAVLink message; [] for none."""
        kind = msg.get_type()
        if kind == "HIGHRES_IMU":
            return [self._imu(msg.xacc, msg.yacc, msg.zacc, msg.xgyro, msg.ygyro, msg.zgyro)]
        if kind in ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3"):
            return [
                self._imu(
                    msg.xacc * MG, msg.yacc * MG, msg.zacc * MG, msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3
                )
            ]
        if kind == "RAW_IMU":
            a, w = self.live.raw_accel_scale, self.live.raw_gyro_scale
            return [self._imu(msg.xacc * a, msg.yacc * a, msg.zacc * a, msg.xgyro * w, msg.ygyro * w, msg.zgyro * w)]
        if kind == "ATTITUDE":
            self.attitude = _enu_quat(msg.roll, msg.pitch, msg.yaw)
            return []
        if kind == "DISTANCE_SENSOR":
            return self._range(msg)
        if kind == "WHEEL_DISTANCE":
            return self._wheels(msg)
        if kind == "SERVO_OUTPUT_RAW":
            return self._servos(msg)
        if kind == "GLOBAL_POSITION_INT":
            return [
                (
                    "/gps",
                    {
                        "header.frame_id": "gps",
                        "latitude": msg.lat / 1e7,
                        "longitude": msg.lon / 1e7,
                        "altitude": msg.alt / 1000.0,
                        "position_covariance_type": 0,
                    },
                )
            ]
        self.unmapped[kind] = self.unmapped.get(kind, 0) + 1
        return []

    def _imu(self, ax: float, ay: float, az: float, wx: float, wy: float, wz: float) -> tuple[str, dict[str, Any]]:
        q = self.attitude
        msg: dict[str, Any] = {
            "header.frame_id": "imu_link",
            "linear_acceleration.x": float(ax),
            "linear_acceleration.y": -float(ay),
            "linear_acceleration.z": -float(az),
            "angular_velocity.x": float(wx),
            "angular_velocity.y": -float(wy),
            "angular_velocity.z": -float(wz),
            "orientation.x": q[0] if q else 0.0,
            "orientation.y": q[1] if q else 0.0,
            "orientation.z": q[2] if q else 0.0,
            "orientation.w": q[3] if q else 1.0,
            "orientation_covariance": [0.0] * 9 if q else [-1.0] + [0.0] * 8,
        }
        return ("/imu", msg)

    def _range(self, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        groups = self.cfg.sensors.sonar.groups()
        if msg.id in self.live.sonar_ids:
            g = self.live.sonar_ids.index(msg.id)
        else:  # MAV_SENSOR_ORIENTATION 0..7: yaw 0, 45, ... 315 deg clockwise (forward = 0)
            yaw = -45.0 * msg.orientation if msg.orientation < 8 else 0.0
            g = min(range(5), key=lambda i: abs((groups[i].yaw_deg - yaw + 180) % 360 - 180))
        cm, hi = float(msg.current_distance), float(msg.max_distance)
        rng = math.inf if hi > 0 and cm >= hi else cm / 100.0
        grp = groups[g]
        return [
            (
                f"/sonar/{'abcde'[g]}",
                {
                    "header.frame_id": f"sonar_{'abcde'[g]}",
                    "radiation_type": 0,
                    "field_of_view": math.radians(grp.beam_width_deg),
                    "min_range": float(msg.min_distance) / 100.0,
                    "max_range": hi / 100.0 if hi > 0 else grp.max_range_m,
                    "range": rng,
                },
            )
        ]

    def _wheels(self, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        n = int(msg.count)
        dist = [float(d) for d in msg.distance[: max(2, n)]]
        if not all(math.isfinite(d) for d in dist[:2]):
            return []
        last, self.wheels = self.wheels, (int(msg.time_usec), dist)
        if last is None or msg.time_usec <= last[0]:
            return []
        dt = (msg.time_usec - last[0]) / 1e6
        r = self.cfg.drive_wheel_radius_m
        speeds = [(d - p) / dt / r for d, p in zip(dist[:2], last[1][:2], strict=True)]
        return [("/tracks/state", {"name": ["left", "right"], "velocity": speeds})]

    def _servos(self, msg: Any) -> list[tuple[str, dict[str, Any]]]:
        w_max = self.cfg.vehicle.v_max_mps / self.cfg.drive_wheel_radius_m
        out = []
        for ch in (self.live.left_servo, self.live.right_servo):
            pwm = float(getattr(msg, f"servo{ch}_raw", 0) or 0)
            out.append(0.0 if pwm == 0 else max(-1.0, min(1.0, (pwm - 1500.0) / self.live.pwm_full_us)) * w_max)
        return [("/tracks/cmd", {"name": ["left", "right"], "velocity": out})]


# Per message, the fields a converted value comes from and the largest magnitude each may have
# (physical bounds with a wide margin: a value beyond them is a corrupt packet, not a motion).
_IMU = {"xacc": 2e3, "yacc": 2e3, "zacc": 2e3, "xgyro": 1e2, "ygyro": 1e2, "zgyro": 1e2}
_SCALED = {"xacc": 2e5, "yacc": 2e5, "zacc": 2e5, "xgyro": 1e5, "ygyro": 1e5, "zgyro": 1e5}  # mG, mrad/s
VALUE_LIMITS: dict[str, dict[str, float]] = {
    "HIGHRES_IMU": _IMU,
    "SCALED_IMU": _SCALED,
    "SCALED_IMU2": _SCALED,
    "SCALED_IMU3": _SCALED,
    "ATTITUDE": {"roll": 2 * math.pi, "pitch": 2 * math.pi, "yaw": 4 * math.pi},
    "GLOBAL_POSITION_INT": {"lat": 90e7, "lon": 180e7, "alt": 1e8},
}


def _enu_quat(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ATTITUDE (NED from FRD: roll, pitch, yaw) as an ENU-from-FLU quaternion (x, y, z, w)."""
    return quat_rpy(roll, -pitch, math.pi / 2 - yaw)
