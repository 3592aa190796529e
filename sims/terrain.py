"""Terrain for the physics prototype: analytic height and normal, and its pybullet body for rays.

Scenarios place things in *surface coordinates* (u along the initial course, w to the left,
metres measured on the ground), so an obstacle "5 m ahead" is 5 m ahead on any slope. Each
terrain maps surface coordinates to the world and answers ``height_normal(x, y)`` in plain
Python; ``ground_at`` answers it for many points at once (compiled with numba for planes and the
ISO 8608 ground on them, the same floats), which the track contact law asks for every node (no
ray casts for the ground).

- ``PlaneTerrain``: flat, or an uphill / downhill / cross slope through the origin.
- ``RampTerrain``: the paper's test ramp: a flat run-in, a 4 m transition, then the slope.
- ``RoughTerrain``: a plane with seeded bumps (sum of random sinusoids), for robustness runs.
- ``SpectralTerrain``: a plane or ramp with ISO 8608 roughness (classes A-E), bumps and stones.
- ``StepTerrain``: flat ground with one step (step-climbing checks).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PlaneTerrain:
    kind: str = "flat"  # flat | uphill | downhill | cross
    slope_deg: float = 0.0

    @functools.cached_property
    def grad(self) -> tuple[float, float]:
        t = math.tan(math.radians(self.slope_deg))
        return {"uphill": (t, 0.0), "downhill": (-t, 0.0), "cross": (0.0, t)}.get(self.kind, (0.0, 0.0))

    def height_normal(self, x: float, y: float) -> tuple[float, Vec3]:
        gx, gy = self.grad
        inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
        return gx * x + gy * y, (-gx * inv, -gy * inv, inv)

    def surface_to_world(self, u: float, w: float) -> tuple[float, float, float]:
        gx, gy = self.grad
        cx, cy = 1.0 / math.sqrt(1.0 + gx * gx), 1.0 / math.sqrt(1.0 + gy * gy)
        x, y = u * cx, w * cy
        return x, y, gx * x + gy * y

    def course_heading(self) -> float:
        return 0.0

    def grid(self, size: float = 60.0, cell: float = 0.25) -> tuple[np.ndarray, float, float, float]:
        return _grid(self.height_normal, size, cell)


@dataclass(frozen=True)
class RampTerrain:
    """Flat run-in of ``run_in_m``, a transition of ``transition_m`` over which the slope builds
    up (a smooth step), then the constant slope along +x (the paper's ramp section of 5 m and
    test section of 8 m end at 16 m, where the field presets' goal line is).

    The paper's ramp has "transition sections" of no stated length. 4 m is the shortest (in
    0.5 m steps) at which the vehicle's sonar does not take the ramp itself for an obstacle on
    any of thirty class E roughness seeds, as the paper's vehicle did not (it steered for the
    obstacle at 4 s, Fig. 15); over 0.5 m every field-1 run turned away from the ramp
    (docs/decisions.md item 23)."""

    kind: str = "uphill"  # uphill | downhill | cross (cross: the test section is tilted sideways)
    slope_deg: float = 9.0
    run_in_m: float = 3.0
    transition_m: float = 4.0

    def _slope_at(self, x: float) -> float:
        """Fraction of the full slope reached at horizontal position x (smooth step)."""
        a = (x - self.run_in_m) / self.transition_m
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
            a = (x - self.run_in_m) / self.transition_m
            if 0 < a < 1:
                gx = 6 * a * (1 - a) / self.transition_m * t * y
        else:
            sign = 1.0 if self.kind == "uphill" else -1.0
            # h(x) = sign * t * integral of the smooth step
            x0, bl = self.run_in_m, self.transition_m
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


@dataclass(frozen=True)
class StepTerrain:
    """A flat ground with a step of ``height_m`` at x = ``x_m`` (its edge rounded over 2 cm)."""

    x_m: float = 3.0
    height_m: float = 0.1
    edge_m: float = 0.02

    def height_normal(self, x: float, y: float) -> tuple[float, Vec3]:
        a = (x - self.x_m) / self.edge_m
        if a <= 0:
            return 0.0, (0.0, 0.0, 1.0)
        if a >= 1:
            return self.height_m, (0.0, 0.0, 1.0)
        h = self.height_m * a * a * (3 - 2 * a)
        gx = self.height_m * 6 * a * (1 - a) / self.edge_m
        inv = 1.0 / math.sqrt(1.0 + gx * gx)
        return h, (-gx * inv, 0.0, inv)

    def surface_to_world(self, u: float, w: float) -> tuple[float, float, float]:
        return u, w, self.height_normal(u, w)[0]

    def course_heading(self) -> float:
        return 0.0

    def grid(self, size: float = 60.0, cell: float = 0.25) -> tuple[np.ndarray, float, float, float]:
        return _grid(self.height_normal, size, cell)


def _grid(fn, size: float, cell: float) -> tuple[np.ndarray, float, float, float]:  # type: ignore[no-untyped-def]
    """Heights on a square grid centred on (size/2 - 5, 0): (heights (n, n) row = y, x0, y0, cell)."""
    xs, ys = _axes(size, cell)
    h = np.array([[fn(float(x), float(y))[0] for x in xs] for y in ys])
    return h, float(xs[0]), float(ys[0]), cell


def _axes(size: float, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """The x and y coordinates of every terrain grid: from (-5, -size/2), ``cell`` apart."""
    n = int(size / cell) + 1
    return -5.0 + np.arange(n) * cell, -size / 2 + np.arange(n) * cell


def frame_at(terrain: Terrain, x: float, y: float, heading: float) -> np.ndarray:
    """World-from-body rotation of a body resting on the terrain at (x, y) with ``heading``."""
    _, n = terrain.height_normal(x, y)
    nv = np.array(n)
    f = np.array([math.cos(heading), math.sin(heading), 0.0])
    f = f - f.dot(nv) * nv
    f /= np.linalg.norm(f)
    left = np.cross(nv, f)
    return np.column_stack([f, left, nv])


# ISO 8608 road classes: the displacement PSD G_d(n0) at n0 = 0.1 cycles/m (geometric mean of
# each class, m^3), falling as (n / n0)^-2.
ISO_8608 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6}
ISO_N0 = 0.1  # cycles/m
ISO_BAND = (0.011, 2.83)  # cycles/m: the band the standard defines (waves of 0.35 .. 90 m)


@dataclass(frozen=True)
class SpectralTerrain:
    """A base terrain (plane or ramp) plus seeded roughness: an isotropic random surface whose
    profile along any line has the ISO 8608 spectrum of ``roughness`` (class A-E), plus discrete
    bumps (smooth mounds) and stones (steep ones), all on a grid of ``cell`` m bilinearly
    interpolated (height and normal from the same patch).

    The surface is synthesised by an inverse FFT of a 2-D spectrum ~ rho^-3 (whose 1-D sections
    fall as n^-2), then scaled so that the mean profile spectrum in the band around n0 equals the
    class's G_d(n0) exactly."""

    base: PlaneTerrain | RampTerrain = field(default_factory=PlaneTerrain)
    roughness: str = "C"
    seed: int = 0
    bumps_per_100m2: float = 2.0
    stones_per_100m2: float = 2.0
    x_range: tuple[float, float] = (-6.0, 42.0)
    y_range: tuple[float, float] = (-12.0, 12.0)
    cell: float = 0.05

    @functools.cached_property
    def _grid(self) -> tuple[list[list[float]], np.ndarray]:
        return rough_grid(self)

    def height_normal(self, x: float, y: float) -> tuple[float, Vec3]:
        h0, n0 = self.base.height_normal(x, y)
        gx, gy = -n0[0] / n0[2], -n0[1] / n0[2]
        rows, _ = self._grid
        c = self.cell
        fx = (x - self.x_range[0]) / c
        fy = (y - self.y_range[0]) / c
        i, j = math.floor(fx), math.floor(fy)
        if 0 <= i < len(rows[0]) - 1 and 0 <= j < len(rows) - 1:
            u, v = fx - i, fy - j
            r0, r1 = rows[j], rows[j + 1]
            h00, h10, h01, h11 = r0[i], r0[i + 1], r1[i], r1[i + 1]
            h0 += (1 - u) * (1 - v) * h00 + u * (1 - v) * h10 + (1 - u) * v * h01 + u * v * h11
            gx += ((1 - v) * (h10 - h00) + v * (h11 - h01)) / c
            gy += ((1 - u) * (h01 - h00) + u * (h11 - h10)) / c
        inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
        return h0, (-gx * inv, -gy * inv, inv)

    def surface_to_world(self, u: float, w: float) -> tuple[float, float, float]:
        x, y, _ = self.base.surface_to_world(u, w)
        return x, y, self.height_normal(x, y)[0]

    def course_heading(self) -> float:
        return 0.0

    def grid(self, size: float = 60.0, cell: float = 0.25) -> tuple[np.ndarray, float, float, float]:
        """Heights for pybullet's heightfield (sonar rays see the rough ground)."""
        xs, ys = _axes(size, cell)
        _, arr = self._grid
        fx = np.clip((xs - self.x_range[0]) / self.cell, 0, arr.shape[1] - 1.001)
        fy = np.clip((ys - self.y_range[0]) / self.cell, 0, arr.shape[0] - 1.001)
        inside_x = (xs >= self.x_range[0]) & (xs <= self.x_range[1])
        inside_y = (ys >= self.y_range[0]) & (ys <= self.y_range[1])
        i, j = fx.astype(int), fy.astype(int)
        u, v = fx - i, fy - j
        rough = (
            arr[j][:, i] * ((1 - u)[None, :] * (1 - v)[:, None])
            + arr[j][:, i + 1] * (u[None, :] * (1 - v)[:, None])
            + arr[j + 1][:, i] * ((1 - u)[None, :] * v[:, None])
            + arr[j + 1][:, i + 1] * (u[None, :] * v[:, None])
        ) * (inside_y[:, None] & inside_x[None, :])
        if isinstance(self.base, PlaneTerrain):
            gx, gy = self.base.grad
            base_h = gx * xs[None, :] + gy * ys[:, None]
        else:
            base_h = np.array([[self.base.height_normal(float(x), float(y))[0] for x in xs] for y in ys])
        return base_h + rough, float(xs[0]), float(ys[0]), cell


def rough_grid(t: SpectralTerrain) -> tuple[list[list[float]], np.ndarray]:
    """The roughness heights of ``t`` (rows along y): as lists (fast scalar reads) and an array."""
    if t.roughness not in ISO_8608:
        raise ValueError(f"roughness must be one of {', '.join(ISO_8608)}, got {t.roughness!r}")
    rng = np.random.default_rng([t.seed, 8608])
    nx = round((t.x_range[1] - t.x_range[0]) / t.cell) + 1
    ny = round((t.y_range[1] - t.y_range[0]) / t.cell) + 1
    h = iso_surface(nx, ny, t.cell, ISO_8608[t.roughness], rng)
    xs = t.x_range[0] + np.arange(nx) * t.cell
    ys = t.y_range[0] + np.arange(ny) * t.cell
    area = (t.x_range[1] - t.x_range[0]) * (t.y_range[1] - t.y_range[0])
    for count, (h_lo, h_hi), (r_lo, r_hi), power in (
        (rng.poisson(t.bumps_per_100m2 * area / 100), (0.03, 0.08), (0.15, 0.40), 2.0),  # mounds
        (rng.poisson(t.stones_per_100m2 * area / 100), (0.05, 0.12), (0.08, 0.18), 4.0),  # stones
    ):
        for _ in range(int(count)):
            cx, cy = rng.uniform(*t.x_range), rng.uniform(*t.y_range)
            hh, rr = rng.uniform(h_lo, h_hi), rng.uniform(r_lo, r_hi)
            sx = slice(
                max(0, int((cx - 3 * rr - t.x_range[0]) / t.cell)), int((cx + 3 * rr - t.x_range[0]) / t.cell) + 1
            )
            sy = slice(
                max(0, int((cy - 3 * rr - t.y_range[0]) / t.cell)), int((cy + 3 * rr - t.y_range[0]) / t.cell) + 1
            )
            d2 = ((xs[sx][None, :] - cx) ** 2 + (ys[sy][:, None] - cy) ** 2) / (rr * rr)
            h[sy, sx] += hh * np.exp(-(d2 ** (power / 2)))
    return h.tolist(), h


def iso_surface(nx: int, ny: int, cell: float, gd_n0: float, rng: np.random.Generator) -> np.ndarray:
    """An isotropic random surface ``(ny, nx)`` whose x profiles have the one-sided displacement
    PSD ``gd_n0 (n / n0)^-2`` (m^3) over ISO 8608's band (levelled by measurement)."""
    kx = np.fft.fftfreq(nx, cell)
    ky = np.fft.fftfreq(ny, cell)
    rho = np.hypot(kx[None, :], ky[:, None])
    lo = max(ISO_BAND[0], 1.0 / (max(nx, ny) * cell))
    amp = np.where((rho >= lo) & (rho <= ISO_BAND[1]), np.maximum(rho, lo) ** -1.5, 0.0)
    spec = amp * (rng.normal(size=rho.shape) + 1j * rng.normal(size=rho.shape))
    h = np.real(np.fft.ifft2(spec))
    g, n = profile_psd(h, cell)
    band = (n > 0.5 * ISO_N0) & (n < 2.0 * ISO_N0)
    measured = float(np.exp(np.mean(np.log(g[band] * (n[band] / ISO_N0) ** 2))))
    return np.asarray(h * math.sqrt(gd_n0 / measured))


def profile_psd(h: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """The mean one-sided PSD (m^3) of the rows of ``h`` (profiles along x), and its frequencies."""
    n = h.shape[1]
    win = np.hanning(n)
    spec = np.fft.rfft((h - h.mean(axis=1, keepdims=True)) * win[None, :], axis=1)
    psd = 2.0 * cell * np.mean(np.abs(spec) ** 2, axis=0) / np.sum(win**2)
    return psd[1:], np.fft.rfftfreq(n, cell)[1:]


Terrain = PlaneTerrain | RampTerrain | RoughTerrain | StepTerrain | SpectralTerrain


def ground_at(terrain: Terrain, pts: np.ndarray) -> np.ndarray:
    """``height_normal`` at every (x, y) of ``pts`` (shape (..., 2)) as (h, nx, ny, nz) (shape
    (..., 4)): compiled for planes and for the rough ground on them, in Python for the rest."""
    flat = pts.reshape(-1, 2)
    if isinstance(terrain, PlaneTerrain):
        out = _plane_at(*terrain.grad, flat)
    elif isinstance(terrain, SpectralTerrain):
        base = ground_at(terrain.base, flat)
        out = _rough_at(terrain._grid[1], terrain.x_range[0], terrain.y_range[0], terrain.cell, flat, base)
    else:
        out = np.array([(h, *n) for h, n in (terrain.height_normal(x, y) for x, y in flat.tolist())])
    return out.reshape(*pts.shape[:-1], 4)


@njit(cache=True)
def _plane_at(gx: float, gy: float, pts: np.ndarray) -> np.ndarray:
    """``PlaneTerrain.height_normal`` at each point."""
    out = np.empty((pts.shape[0], 4))
    inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
    for k in range(pts.shape[0]):
        out[k, 0] = gx * pts[k, 0] + gy * pts[k, 1]
        out[k, 1], out[k, 2], out[k, 3] = -gx * inv, -gy * inv, inv
    return out


@njit(cache=True)
def _rough_at(rough: np.ndarray, x0: float, y0: float, c: float, pts: np.ndarray, base: np.ndarray) -> np.ndarray:
    """``SpectralTerrain.height_normal`` at each point, given its base terrain's there."""
    out = np.empty((pts.shape[0], 4))
    rows, cols = rough.shape
    for k in range(pts.shape[0]):
        x, y = pts[k, 0], pts[k, 1]
        h0 = base[k, 0]
        gx, gy = -base[k, 1] / base[k, 3], -base[k, 2] / base[k, 3]
        fx = (x - x0) / c
        fy = (y - y0) / c
        i, j = math.floor(fx), math.floor(fy)
        if 0 <= i < cols - 1 and 0 <= j < rows - 1:
            u, v = fx - i, fy - j
            h00, h10, h01, h11 = rough[j, i], rough[j, i + 1], rough[j + 1, i], rough[j + 1, i + 1]
            h0 += (1 - u) * (1 - v) * h00 + u * (1 - v) * h10 + (1 - u) * v * h01 + u * v * h11
            gx += ((1 - v) * (h10 - h00) + v * (h11 - h01)) / c
            gy += ((1 - u) * (h01 - h00) + u * (h11 - h10)) / c
        inv = 1.0 / math.sqrt(1.0 + gx * gx + gy * gy)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = h0, -gx * inv, -gy * inv, inv
    return out
