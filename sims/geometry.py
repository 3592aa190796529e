"""Planar geometry of the ground plane: obstacles, ray casts, footprint clearance, slope frames.

Positions are in the ground plane's own 2-D coordinates (m): the start pose is the origin,
the initial course is +x, +y is to the left. ``SlopeFrame`` embeds the plane in the world.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from workbench.core.config import signed_slope

SLOPE_KINDS = ("flat", "uphill", "downhill", "cross")


@dataclass(frozen=True)
class Box:
    """An obstacle box (or a rock's bounding box): centre, half sizes along its own axes, yaw."""

    cx: float
    cy: float
    hx: float
    hy: float
    yaw: float = 0.0
    height: float = 0.6
    kind: str = "box"

    def corners(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        local = np.array([[self.hx, self.hy], [-self.hx, self.hy], [-self.hx, -self.hy], [self.hx, -self.hy]])
        rot = np.array([[c, -s], [s, c]])
        return local @ rot.T + np.array([self.cx, self.cy])

    def to_dict(self) -> dict[str, float | str]:
        return {
            "kind": self.kind,
            "cx": self.cx,
            "cy": self.cy,
            "hx": self.hx,
            "hy": self.hy,
            "yaw": self.yaw,
            "height": self.height,
        }


@dataclass(frozen=True)
class Circle:
    """A tree trunk or pole: centre and radius."""

    cx: float
    cy: float
    r: float
    height: float = 2.0
    kind: str = "tree"

    def to_dict(self) -> dict[str, float | str]:
        return {"kind": self.kind, "cx": self.cx, "cy": self.cy, "r": self.r, "height": self.height}


Obstacle = Box | Circle


def ray_distance(ox: float, oy: float, dx: float, dy: float, obstacles: list[Obstacle]) -> float:
    """Distance along the unit ray (o, d) to the first obstacle, inf when none is hit."""
    best = math.inf
    for ob in obstacles:
        if isinstance(ob, Circle):
            fx, fy = ox - ob.cx, oy - ob.cy
            b = fx * dx + fy * dy
            c = fx * fx + fy * fy - ob.r * ob.r
            disc = b * b - c
            if disc >= 0:
                t = -b - math.sqrt(disc)
                if t >= 0:
                    best = min(best, t)
        else:
            # Slab test in the box's own frame.
            c, s = math.cos(ob.yaw), math.sin(ob.yaw)
            px, py = ox - ob.cx, oy - ob.cy
            lx, ly = c * px + s * py, -s * px + c * py
            ldx, ldy = c * dx + s * dy, -s * dx + c * dy
            t0, t1 = -math.inf, math.inf
            hit = True
            for p, d, h in ((lx, ldx, ob.hx), (ly, ldy, ob.hy)):
                if abs(d) < 1e-12:
                    if abs(p) > h:
                        hit = False
                        break
                else:
                    a, b2 = (-h - p) / d, (h - p) / d
                    if a > b2:
                        a, b2 = b2, a
                    t0, t1 = max(t0, a), min(t1, b2)
            if hit and t0 <= t1 and t1 >= 0:
                best = min(best, max(t0, 0.0))
    return best


Point = tuple[float, float]


def _seg_dist(p: Point, a: Point, b: Point) -> float:
    abx, aby = b[0] - a[0], b[1] - a[1]
    den = abx * abx + aby * aby
    t = ((p[0] - a[0]) * abx + (p[1] - a[1]) * aby) / den if den > 1e-12 else 0.0
    t = 0.0 if t < 0.0 else 1.0 if t > 1.0 else t
    return math.hypot(p[0] - (a[0] + t * abx), p[1] - (a[1] + t * aby))


def _inside(p: Point, poly: list[Point]) -> bool:
    sign = 0.0
    for i in range(4):
        a, b = poly[i], poly[(i + 1) % 4]
        cross = (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
        if cross != 0:
            if sign == 0:
                sign = math.copysign(1.0, cross)
            elif math.copysign(1.0, cross) != sign:
                return False
    return True


def footprint(x: float, y: float, theta: float, length: float, width: float) -> list[Point]:
    """Corners of the vehicle's rectangular footprint."""
    c, s = math.cos(theta), math.sin(theta)
    hx, hy = 0.5 * length, 0.5 * width
    return [(x + c * lx - s * ly, y + s * lx + c * ly) for lx, ly in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]


def clearance(poly: list[Point], ob: Obstacle) -> float:
    """Distance between the footprint polygon and an obstacle; <= 0 means contact."""
    if isinstance(ob, Circle):
        c = (ob.cx, ob.cy)
        if _inside(c, poly):
            return -ob.r
        return min(_seg_dist(c, poly[i], poly[(i + 1) % 4]) for i in range(4)) - ob.r
    other = [(float(a), float(b)) for a, b in ob.corners()]
    if any(_inside(p, other) for p in poly) or any(_inside(p, poly) for p in other):
        return 0.0
    d = min(_seg_dist(p, other[i], other[(i + 1) % 4]) for p in poly for i in range(4))
    return min(d, *(_seg_dist(p, poly[i], poly[(i + 1) % 4]) for p in other for i in range(4)))


@dataclass(frozen=True)
class SlopeFrame:
    """Embedding of the ground plane in the world: in-plane axes e1 (initial course), e2 (left)."""

    kind: str
    slope_deg: float

    @cached_property
    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = math.radians(self.slope_deg)
        if self.kind == "uphill":
            e1, e2 = np.array([math.cos(s), 0.0, math.sin(s)]), np.array([0.0, 1.0, 0.0])
        elif self.kind == "downhill":
            e1, e2 = np.array([math.cos(s), 0.0, -math.sin(s)]), np.array([0.0, 1.0, 0.0])
        elif self.kind == "cross":
            e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, math.cos(s), math.sin(s)])
        else:
            e1, e2 = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
        return e1, e2, np.cross(e1, e2)

    @property
    def signed_slope_deg(self) -> float:
        """The slope as the paper's Table VI signs it (``workbench.core.config.signed_slope``)."""
        return signed_slope(self.kind, self.slope_deg)

    def rotation(self, theta: float) -> np.ndarray:
        """World-from-base_link rotation for a heading ``theta`` in the plane."""
        e1, e2, n = self.axes
        c, s = math.cos(theta), math.sin(theta)
        out = np.empty((3, 3))
        out[:, 0] = c * e1 + s * e2
        out[:, 1] = -s * e1 + c * e2
        out[:, 2] = n
        return out

    def world(self, x: float, y: float, z: float = 0.0) -> np.ndarray:
        e1, e2, n = self.axes
        return x * e1 + y * e2 + z * n


def quat_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix."""
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = 0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        w, x, y, z = (r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        w, x, y, z = (r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        w, x, y, z = (r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s
    return x, y, z, w


def euler_zyx(r: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a rotation matrix, ZYX convention (REP-103)."""
    pitch = -math.asin(max(-1.0, min(1.0, r[2, 0])))
    return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
