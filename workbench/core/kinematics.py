"""Skid-steer kinematics of the tracked chassis, the paper's Eq. (1)-(4), with the track width as a parameter.

Track speeds are drive-wheel angular speeds (rad/s); belt speed is omega * r. The effective track
width defaults to the paper's D + 2b, but a physics model or a log gives another (see
``analysis`` for the fit); every function takes it explicitly.
"""

from __future__ import annotations

import math


def forward(omega_l: float, omega_r: float, radius: float, width: float) -> tuple[float, float]:
    """Eq. (1): centre speed v (m/s) and yaw rate (rad/s, positive = left) from drive-wheel speeds."""
    v_l, v_r = omega_l * radius, omega_r * radius
    return 0.5 * (v_l + v_r), (v_r - v_l) / width


def inverse(v: float, yaw_rate: float, radius: float, width: float) -> tuple[float, float]:
    """Drive-wheel speeds (rad/s) that give centre speed ``v`` and ``yaw_rate`` under Eq. (1)."""
    half = 0.5 * yaw_rate * width
    return (v - half) / radius, (v + half) / radius


def turning_radius(v_l: float, v_r: float, width: float) -> float:
    """Eq. (3): R = (2 v_slow + dv) W / (2 dv), dv = |v_l - v_r|; inf when driving straight."""
    dv = abs(v_l - v_r)
    if dv == 0.0:
        return math.inf
    return (2.0 * min(v_l, v_r) + dv) * width / (2.0 * dv)


def steering_angle_deg(lateral_m: float, safety_margin_m: float, trigger_distance_m: float) -> float:
    """Eq. (4): theta_m = arctan((q + R_i) / L_T) in degrees, for a lateral clearance R_i."""
    return math.degrees(math.atan((safety_margin_m + lateral_m) / trigger_distance_m))


def integrate(x: float, y: float, theta: float, v: float, yaw_rate: float, dt: float) -> tuple[float, float, float]:
    """Advance a planar pose (m, m, rad) by dt seconds along the exact arc of (v, yaw_rate)."""
    if abs(yaw_rate) < 1e-9:
        return x + v * math.cos(theta) * dt, y + v * math.sin(theta) * dt, theta
    th1 = theta + yaw_rate * dt
    r = v / yaw_rate
    return x + r * (math.sin(th1) - math.sin(theta)), y - r * (math.cos(th1) - math.cos(theta)), th1


def wrap_angle(a: float) -> float:
    """Wrap an angle to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
