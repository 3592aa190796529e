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
- ``imu_reading``: what the IMU measures of the chassis's motion (specific force and angular
  rate at its lever arm, in its mounting frame, with noise and bias).
- ``ImuNoise``: that noise and bias as a data sheet gives them (``[sensors.imu]``: white noise
  density, in-run bias stability as a Gauss-Markov wander, a constant residual).
- ``rays_that_may_hit``: which sonar rays Bullet needs to cast at all (a ray that provably
  misses the ground and every obstacle reads "no echo" either way).

The per-sample arithmetic is compiled with numba (plain floats, no fast-math: the same floats
as the Python source, which ``NUMBA_DISABLE_JIT=1`` runs).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from workbench.core.config import ImuConfig

Vec = tuple[float, float, float]


@njit(cache=True)
def to_body(v: tuple[float, ...], rot: tuple[float, ...]) -> Vec:
    """World vector -> body frame (rot row-major world-from-body)."""
    return (
        rot[0] * v[0] + rot[3] * v[1] + rot[6] * v[2],
        rot[1] * v[0] + rot[4] * v[1] + rot[7] * v[2],
        rot[2] * v[0] + rot[5] * v[1] + rot[8] * v[2],
    )


@njit(cache=True)
def _cross(a: tuple[float, ...], b: tuple[float, ...]) -> Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True)
def _apply(m: tuple[float, ...], v: tuple[float, ...]) -> Vec:
    return (
        m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
        m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
        m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
    )


@njit(cache=True)
def imu_reading(
    lin: tuple[float, ...],
    prev_lin: tuple[float, ...],
    ang: tuple[float, ...],
    prev_ang: tuple[float, ...],
    rot: tuple[float, ...],
    dt: float,
    g: float,
    lever: tuple[float, ...],
    mount: tuple[float, ...],
    z: np.ndarray,
    accel_std: float,
    gyro_std: float,
    bias: tuple[float, ...],
) -> tuple[Vec, Vec]:
    """(specific force m/s^2, angular rate rad/s) the IMU reads, from the chassis's world
    velocities now and one step (``dt``) before, ``rot`` (row-major world-from-body), the
    lever arm (base_link, m) and the mounting (row-major sensor-from-base_link); ``z`` holds
    six standard normal draws (accel x, y, z, then gyro), scaled as numpy's ``normal(0, std)``
    scales them; ``bias`` the six biases in the same order (:class:`ImuNoise`)."""
    acc_w = ((lin[0] - prev_lin[0]) / dt, (lin[1] - prev_lin[1]) / dt, (lin[2] - prev_lin[2]) / dt + g)
    fb = to_body(acc_w, rot)
    wb = to_body(ang, rot)
    # Lever arm of the IMU mounting: a = a_c + alpha x r + w x (w x r), in base_link.
    ab = to_body(((ang[0] - prev_ang[0]) / dt, (ang[1] - prev_ang[1]) / dt, (ang[2] - prev_ang[2]) / dt), rot)
    wxr = _cross(wb, lever)
    c1, c2 = _cross(ab, lever), _cross(wb, wxr)
    fb = _apply(mount, (fb[0] + (c1[0] + c2[0]), fb[1] + (c1[1] + c2[1]), fb[2] + (c1[2] + c2[2])))
    wb = _apply(mount, wb)
    na = (0.0 + accel_std * z[0], 0.0 + accel_std * z[1], 0.0 + accel_std * z[2])
    nw = (0.0 + gyro_std * z[3], 0.0 + gyro_std * z[4], 0.0 + gyro_std * z[5])
    accel = (fb[0] + na[0] + bias[0], fb[1] + na[1] + bias[1], fb[2] + na[2] + bias[2])
    gyro = (wb[0] + nw[0] + bias[3], wb[1] + nw[1] + bias[4], wb[2] + nw[2] + bias[5])
    return accel, gyro


# The in-run bias: flicker noise, as the sum of three first-order Gauss-Markov processes a decade
# apart in correlation time, each of standard deviation s. Their sum's Allan deviation is flat at
# FLICKER_FLOOR x s from about 30 s to 2000 s (measured over 40 h of it: 0.713-0.740); a data
# sheet's in-run bias stability B is that floor read as flicker noise reads, 0.664 B (IEEE Std
# 952), so s = 0.664 B / FLICKER_FLOOR.
BIAS_CORRELATION_S = (10.0, 100.0, 1000.0)
FLICKER_FLOOR = 0.72
DRAWS = 6 * len(BIAS_CORRELATION_S)


class ImuNoise:
    """The IMU's noise beyond the ideal reading, sample by sample: white noise of the data sheet's
    density at the sample rate, a constant residual bias and an in-run bias that wanders."""

    def __init__(self, imu: ImuConfig) -> None:
        root = math.sqrt(imu.rate_hz)
        self.accel_std, self.gyro_std = imu.accel_noise_density * root, imu.gyro_noise_density * root
        self.decay = np.array([math.exp(-1.0 / (imu.rate_hz * t)) for t in BIAS_CORRELATION_S])[:, None]
        a, g = (0.664 / FLICKER_FLOOR * b for b in (imu.accel_bias_instability, imu.gyro_bias_instability))
        self.drive = np.sqrt(1.0 - self.decay * self.decay) * np.array([a, a, a, g, g, g])
        self.offset = np.array([imu.accel_bias] * 3 + [imu.gyro_bias] * 3)
        self.wander = np.zeros((len(BIAS_CORRELATION_S), 6))

    def bias(self, z: np.ndarray) -> tuple[float, ...]:
        """This sample's six biases (accel x, y, z, then gyro) after one step of the wander,
        driven by ``DRAWS`` standard normal draws ``z`` (six per process)."""
        return _wander_step(self.wander, self.decay, self.drive, self.offset, z)


@njit(cache=True)
def _wander_step(
    wander: np.ndarray, decay: np.ndarray, drive: np.ndarray, offset: np.ndarray, z: np.ndarray
) -> tuple[float, float, float, float, float, float]:
    """One step of the Gauss-Markov processes (``wander``: processes x 6, updated in place) and
    the six biases they and ``offset`` give; the processes summed in order, as numpy's sum over
    the first axis adds them."""
    n = wander.shape[0]
    out = np.empty(6)
    for j in range(6):
        total = 0.0
        for p in range(n):
            w = decay[p, 0] * wander[p, j] + drive[p, j] * z[p * 6 + j]
            wander[p, j] = w
            total = w if p == 0 else total + w
        out[j] = offset[j] + total
    return out[0], out[1], out[2], out[3], out[4], out[5]


@njit(cache=True)
def rays_that_may_hit(
    pos: tuple[float, ...],
    rot: tuple[float, ...],
    froms: np.ndarray,
    tos: np.ndarray,
    plane: tuple[float, float],
    spheres: np.ndarray,
    slack: float,
) -> np.ndarray:
    """For rays given in the chassis frame (``froms``, ``tos``: n x 3, as ``rayTestBatch`` takes
    them with the chassis as parent; ``rot`` row-major world-from-body): False where a ray
    provably hits nothing, True where it may. A ray misses when both of its ends lie more than
    ``slack`` above the ground, the plane z = gx x + gy y (``plane`` = (gx, gy); NaN for any
    other ground, where every ray may hit it), and its segment passes farther than ``slack``
    outside every obstacle's bounding sphere (``spheres``: m x (x, y, z, radius))."""
    n = froms.shape[0]
    out = np.ones(n, dtype=np.bool_)
    gx, gy = plane
    if math.isnan(gx):
        return out
    inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
    for i in range(n):
        a = to_world(froms[i], pos, rot)
        b = to_world(tos[i], pos, rot)
        if (a[2] - gx * a[0] - gy * a[1]) * inv <= slack or (b[2] - gx * b[0] - gy * b[1]) * inv <= slack:
            continue
        d = (b[0] - a[0], b[1] - a[1], b[2] - a[2])
        dd = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        near = False
        for s in range(spheres.shape[0]):
            c = (spheres[s, 0] - a[0], spheres[s, 1] - a[1], spheres[s, 2] - a[2])
            t = min(1.0, max(0.0, (c[0] * d[0] + c[1] * d[1] + c[2] * d[2]) / dd)) if dd > 0.0 else 0.0
            e = (c[0] - t * d[0], c[1] - t * d[1], c[2] - t * d[2])
            if math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) <= spheres[s, 3] + slack:
                near = True
                break
        out[i] = near
    return out


@njit(cache=True)
def to_world(v: np.ndarray, pos: tuple[float, ...], rot: tuple[float, ...]) -> Vec:
    """Body point -> world (rot row-major world-from-body, pos the body's origin)."""
    return (
        pos[0] + rot[0] * v[0] + rot[1] * v[1] + rot[2] * v[2],
        pos[1] + rot[3] * v[0] + rot[4] * v[1] + rot[5] * v[2],
        pos[2] + rot[6] * v[0] + rot[7] * v[1] + rot[8] * v[2],
    )


@njit(cache=True)
def _mahony(
    q: tuple[float, ...], gyro: tuple[float, ...], accel: tuple[float, ...], gain: float, dt: float
) -> tuple[float, float, float, float]:
    x, y, z, w = q
    ax, ay, az = accel
    norm = math.sqrt(ax * ax + ay * ay + az * az)
    ex = ey = ez = 0.0
    if norm > 1e-6 and gain > 0.0:
        ax, ay, az = ax / norm, ay / norm, az / norm
        # gravity "up" in the body frame from the estimate: third row of R(q)^T
        vx = 2.0 * (x * z - w * y)
        vy = 2.0 * (w * x + y * z)
        vz = w * w - x * x - y * y + z * z
        ex, ey, ez = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
    gx = gyro[0] + gain * ex
    gy = gyro[1] + gain * ey
    gz = gyro[2] + gain * ez
    h = 0.5 * dt
    nw = w - h * (x * gx + y * gy + z * gz)
    nx = x + h * (w * gx + y * gz - z * gy)
    ny = y + h * (w * gy - x * gz + z * gx)
    nz = z + h * (w * gz + x * gy - y * gx)
    n = math.sqrt(nx * nx + ny * ny + nz * nz + nw * nw)
    return (nx / n, ny / n, nz / n, nw / n)


class AttitudeFilter:
    """Mahony filter on quaternions (x, y, z, w), world-from-body."""

    def __init__(self, quat: tuple[float, float, float, float], gain: float) -> None:
        self.q = quat
        self.gain = gain

    def update(self, gyro: tuple[float, ...], accel: tuple[float, ...], dt: float) -> tuple[float, float, float, float]:
        self.q = _mahony(self.q, gyro, accel, self.gain, dt)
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
