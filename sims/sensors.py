"""What the simulated sensors add to the truth: an attitude filter for the IMU's orientation and
a quantised encoder on each drive sprocket.

- ``AttitudeFilter``: a Mahony complementary filter (proportional gain ``[sensors.imu]
  ahrs_gain``, 1/s) integrating the noisy gyro and pulling the tilt towards the measured
  specific force, as an IMU's own fusion does: the /imu orientation of a simulated run is this
  estimate (its yaw drifts with the gyro's bias, its tilt errs while the vehicle accelerates),
  not the simulator's truth, which stays on /odom. It starts from the true attitude (a filter
  that settled at rest before the run).
- ``Encoder``: the sprocket's angle counted in ``[sensors] encoder_cpr`` counts per revolution;
  a speed sample is the counts since the previous sample over the time between them.
"""

from __future__ import annotations

import math


class AttitudeFilter:
    """Mahony filter on quaternions (x, y, z, w), world-from-body."""

    def __init__(self, quat: tuple[float, float, float, float], gain: float) -> None:
        self.q = quat
        self.gain = gain

    def update(self, gyro: tuple[float, ...], accel: tuple[float, ...], dt: float) -> tuple[float, float, float, float]:
        x, y, z, w = self.q
        ax, ay, az = accel
        norm = math.sqrt(ax * ax + ay * ay + az * az)
        ex = ey = ez = 0.0
        if norm > 1e-6 and self.gain > 0.0:
            ax, ay, az = ax / norm, ay / norm, az / norm
            # gravity "up" in the body frame from the estimate: third row of R(q)^T
            vx = 2.0 * (x * z - w * y)
            vy = 2.0 * (w * x + y * z)
            vz = w * w - x * x - y * y + z * z
            ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
        gx = gyro[0] + self.gain * ex
        gy = gyro[1] + self.gain * ey
        gz = gyro[2] + self.gain * ez
        h = 0.5 * dt
        nw = w - h * (x * gx + y * gy + z * gz)
        nx = x + h * (w * gx + y * gz - z * gy)
        ny = y + h * (w * gy - x * gz + z * gx)
        nz = z + h * (w * gz + x * gy - y * gx)
        n = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
        self.q = (nx / n, ny / n, nz / n, nw / n)
        return self.q


class Encoder:
    """A quantised sprocket encoder: angle in counts, speed from counts between samples."""

    def __init__(self, cpr: int) -> None:
        self.per_count = 2.0 * math.pi / cpr
        self.angle = 0.0  # rad, the sprocket's true angle
        self.last_count = 0
        self.last_t = 0.0

    def advance(self, omega: float, dt: float) -> None:
        self.angle += omega * dt

    def sample(self, t: float) -> float:
        """Speed (rad/s) from the counts since the last sample at ``t`` seconds."""
        count = math.floor(self.angle / self.per_count)
        span = t - self.last_t
        speed = (count - self.last_count) * self.per_count / span if span > 0 else 0.0
        self.last_count, self.last_t = count, t
        return speed
