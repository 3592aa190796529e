"""Terrain for the physics prototype: analytic height and normal, and its pybullet body for rays.

Scenarios place things in *surface coordinates* (u along the initial course, w to the left,
metres measured on the ground), so an obstacle "5 m ahead" is 5 m ahead on any slope. Each
terrain maps surface coordinates to the world and answers ``height_normal(x, y)`` in plain
Python, which the track contact law calls for every node (no ray casts for the ground).

- ``PlaneTerrain``: flat, or an uphill / downhill / cross slope through the origin.
- ``RampTerrain``: the paper's test ramp: a flat run-in, then the slope (ramp + test section).
- ``RoughTerrain``: a plane with seeded bumps (sum of random sinusoids), for robustness runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlaneTerrain:
    kind: str = "flat"  # flat | uphill | downhill | cross
    slope_deg: float = 0.0

    @property
    def _grad(self) -> tuple[float, float]:
        t = math.tan(math.radians(self.slope_deg))
        return {"uphill": (t, 0.0), "downhill": (-t, 0.0), "cross": (0.0, t)}.get(self.kind, (0.0, 0.0))

    def height_normal(self, x: float, y: float) -> tuple[float, Vec3]:
        gx, gy = self._grad
        inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
        return gx * x + gy * y, (-gx * inv, -gy * inv, inv)

    def surface_to_world(self, u: float, w: float) -> tuple[float, float, float]:
        gx, gy = self._grad
        cx, cy = 1.0 / math.sqrt(1.0 + gx * gx), 1.0 / math.sqrt(1.0 + gy * gy)
        x, y = u * cx, w * cy
        return x, y, gx * x + gy * y

    def course_heading(self) -> float:
        return 0.0

    def grid(self, size: float = 60.0, cell: float = 0.25) -> tuple[np.ndarray, float, float, float]:
        return _grid(self.height_normal, size, cell)


@dataclass(frozen=True)
class RampTerrain:
    """Flat run-in of ``run_in_m``, then a constant slope (ramp and test section) along +x."""

    kind: str = "uphill"  # uphill | downhill | cross (cross: the test section is tilted sideways)
    slope_deg: float = 9.0
    run_in_m: float = 3.0
    ramp_m: float = 5.0
    test_m: float = 8.0
    blend_m: float = 0.5  # the slope changes over this length (a kink throws the vehicle)

    def _slope_at(self, x: float) -> float:
        """Fraction of the full slope reached at horizontal position x (smooth step)."""
        a = (x - self.run_in_m) / self.blend_m
        if a <= 0:
            return 0.0
        if a >= 1:
            return 1.0
        return a * a * (3 - 2 * a)

    def height_normal(self, x: float, y: float) -> tuple[float, Vec3]:
        t = math.tan(math.radians(self.slope_deg))
        if self.kind == "cross":
            f = self._slope_at(x)
            gx, h = 0.0, f * t * y
            gy = f * t
            # d/dx of the blend term (small): included for a consistent normal
            a = (x - self.run_in_m) / self.blend_m
            if 0 < a < 1:
                gx = 6 * a * (1 - a) / self.blend_m * t * y
        else:
            sign = 1.0 if self.kind == "uphill" else -1.0
            # h(x) = sign * t * integral of the smooth step
            x0, bl = self.run_in_m, self.blend_m
            if x <= x0:
                h, gx = 0.0, 0.0
            elif x >= x0 + bl:
                h, gx = sign * t * (x - x0 - 0.5 * bl), sign * t
            else:
                a = (x - x0) / bl
                h = sign * t * bl * (a**3 - 0.5 * a**4)
                gx = sign * t * a * a * (3 - 2 * a)
            gy = 0.0
        inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
        return h, (-gx * inv, -gy * inv, inv)

    def surface_to_world(self, u: float, w: float) -> tuple[float, float, float]:
        # Walk the profile along x in small steps to convert surface length to horizontal x.
        x, s = 0.0, 0.0
        step = 0.05
        while s < u:
            _, n = self.height_normal(x, 0.0)
            ds = step / max(n[2], 1e-6) if self.kind != "cross" else step
            if s + ds > u:
                x += step * (u - s) / ds
                break
            s += ds
            x += step
        h, n = self.height_normal(x, 0.0)
        if self.kind == "cross":
            f = self._slope_at(x)
            t = math.tan(math.radians(self.slope_deg)) * f
            y = w / math.sqrt(1 + t * t)
            return x, y, t * y
        return x, w, h

    def course_heading(self) -> float:
        return 0.0

    def grid(self, size: float = 60.0, cell: float = 0.25) -> tuple[np.ndarray, float, float, float]:
        return _grid(self.height_normal, size, cell)


@dataclass(frozen=True)
class RoughTerrain:
    """A plane (flat or sloped) with seeded bumps: sum of ``waves`` random sinusoids."""

    base: PlaneTerrain = field(default_factory=PlaneTerrain)
    seed: int = 0
    amplitude_m: float = 0.04
    waves: int = 6

    def _waves(self) -> list[tuple[float, float, float, float]]:
        rng = np.random.default_rng([self.seed, 99])
        out = []
        for _ in range(self.waves):
            k = float(rng.uniform(0.8, 3.0))  # rad/m
            ang = float(rng.uniform(0, math.pi))
            phase = float(rng.uniform(0, 2 * math.pi))
            amp = self.amplitude_m / math.sqrt(self.waves) * float(rng.uniform(0.5, 1.5))
            out.append((k * math.cos(ang), k * math.sin(ang), phase, amp))
        return out

    def height_normal(self, x: float, y: float) -> tuple[float, Vec3]:
        h0, n0 = self.base.height_normal(x, y)
        gx, gy = -n0[0] / n0[2], -n0[1] / n0[2]
        h = h0
        for kx, ky, ph, amp in self._cached_waves:
            arg = kx * x + ky * y + ph
            h += amp * math.sin(arg)
            c = amp * math.cos(arg)
            gx += c * kx
            gy += c * ky
        inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
        return h, (-gx * inv, -gy * inv, inv)

    @property
    def _cached_waves(self) -> list[tuple[float, float, float, float]]:
        cached = self.__dict__.get("_w")
        if cached is None:
            cached = self._waves()
            object.__setattr__(self, "_w", cached)
        return cached

    def surface_to_world(self, u: float, w: float) -> tuple[float, float, float]:
        x, y, _ = self.base.surface_to_world(u, w)
        return x, y, self.height_normal(x, y)[0]

    def course_heading(self) -> float:
        return 0.0

    def grid(self, size: float = 60.0, cell: float = 0.25) -> tuple[np.ndarray, float, float, float]:
        return _grid(self.height_normal, size, cell)


Terrain = PlaneTerrain | RampTerrain | RoughTerrain


def _grid(fn, size: float, cell: float) -> tuple[np.ndarray, float, float, float]:  # type: ignore[no-untyped-def]
    """Heights on a square grid centred on (size/2 - 5, 0): (heights (n, n) row = y, x0, y0, cell)."""
    n = int(size / cell) + 1
    x0, y0 = -5.0, -size / 2
    xs = x0 + np.arange(n) * cell
    ys = y0 + np.arange(n) * cell
    h = np.array([[fn(float(x), float(y))[0] for x in xs] for y in ys])
    return h, x0, y0, cell


def frame_at(terrain: Terrain, x: float, y: float, heading: float) -> np.ndarray:
    """World-from-body rotation of a body resting on the terrain at (x, y) with ``heading``."""
    _, n = terrain.height_normal(x, y)
    nv = np.array(n)
    f = np.array([math.cos(heading), math.sin(heading), 0.0])
    f = f - f.dot(nv) * nv
    f /= np.linalg.norm(f)
    left = np.cross(nv, f)
    return np.column_stack([f, left, nv])
