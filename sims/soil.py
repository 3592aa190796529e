"""The soil under a track, as pure functions: Bekker pressure-sinkage with plastic sinkage and
elastic unloading / reloading, Bekker's compaction resistance, Janosi-Hanamoto shear.

- Pressure-sinkage (Bekker): ``p = (kc / b + kphi) z^n`` for virgin loading, ``b`` the track's
  width (the smaller side of its contact patch).
- Repetitive loading (as RecurDyn describes it for track shoes): once a point has been pressed
  to ``z_u`` (pressure ``p_u``), unloading and reloading follow a straight line of slope ``k_u``
  until the sinkage passes ``z_u`` again. ``k_u`` comes from the *sinkage ratio* ``s_r``: the
  fraction of ``z_u`` recovered elastically, so the line reaches zero pressure at
  ``(1 - s_r) z_u`` and ``k_u = p_u / (s_r z_u)``. (RecurDyn's help names the sinkage ratio in
  this relation; its formula is an image we could not read, and this is our reading of it.) A
  second pass over a rut therefore sinks less: the rut carries up to ``p_u`` before it deepens.
- Compaction resistance (Bekker): making a rut of depth ``z`` costs ``b (kc/b + kphi)
  z^(n+1) / (n+1)`` per metre travelled; deepening a rut from ``z0`` costs the difference.
- Shear (Janosi-Hanamoto): ``tau = (c + sigma tan(phi)) (1 - exp(-j / K))``.

Defaults (``[soil]``): n = 1, kc = 0 and kphi = the paper's terrain stiffness (4.7613e-4 N/mm^3),
so that ``p = k z`` reproduces Table IV for any track width; give kc and kphi (and n) to model
a soil from Wong's or Bekker's tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from workbench.core.config import Config


@dataclass(frozen=True)
class SoilLaw:
    kc: float  # N/m^(n+1), cohesive modulus
    kphi: float  # N/m^(n+2), frictional modulus
    n: float  # sinkage exponent
    b: float  # m, track width
    c: float  # Pa, cohesion
    tanphi: float  # tan(friction angle)
    K: float  # m, shear deformation modulus
    sinkage_ratio: float  # fraction of the sinkage recovered elastically on unloading

    @classmethod
    def of(cls, cfg: Config) -> SoilLaw:
        s, v = cfg.soil, cfg.vehicle
        b = v.body_width_m - v.gauge_m
        kphi = s.kphi if s.kphi is not None else s.stiffness_n_per_m3 - s.kc / b
        return cls(
            kc=s.kc,
            kphi=kphi,
            n=s.n,
            b=b,
            c=s.cohesion_pa,
            tanphi=math.tan(math.radians(s.friction_angle_deg)),
            K=s.shear_modulus_m,
            sinkage_ratio=s.sinkage_ratio,
        )

    @property
    def k(self) -> float:
        """kc / b + kphi: the modulus of the track's pressure-sinkage curve."""
        return self.kc / self.b + self.kphi

    def pressure(self, z: float) -> float:
        """Virgin loading: pressure (Pa) at sinkage ``z`` (m)."""
        return self.k * z**self.n if z > 0.0 else 0.0

    def sinkage(self, p: float) -> float:
        """Virgin loading: the sinkage (m) that carries pressure ``p`` (Pa)."""
        return (p / self.k) ** (1.0 / self.n) if p > 0.0 else 0.0

    def work(self, z: float) -> float:
        """Work per unit area to press virgin soil to ``z``: the integral of p dz (J/m^2)."""
        return self.k * z ** (self.n + 1.0) / (self.n + 1.0) if z > 0.0 else 0.0

    def normal(self, z: float, z_u: float) -> tuple[float, float]:
        """Pressure at sinkage ``z`` where the soil was pressed to ``z_u`` before, and the new
        ``z_u`` (plastic: it only grows)."""
        if z >= z_u:
            return self.pressure(z), z
        if z <= 0.0 or self.sinkage_ratio <= 0.0:
            return 0.0, z_u
        p_u = self.pressure(z_u)
        k_u = p_u / (self.sinkage_ratio * z_u)
        return max(0.0, p_u - k_u * (z_u - z)), z_u

    def compaction_resistance(self, z: float, z_before: float = 0.0) -> float:
        """Force (N) against the motion of a track that deepens a rut from ``z_before`` to ``z``."""
        return self.b * max(0.0, self.work(z) - self.work(z_before))

    def shear(self, sigma: float, j: float) -> float:
        """Janosi-Hanamoto shear stress (Pa) at normal stress ``sigma`` and shear displacement ``j``."""
        return (self.c + sigma * self.tanphi) * (1.0 - math.exp(-abs(j) / self.K))


def wong_slip_thrust(law: SoilLaw, weight: float, area: float, length: float, slip: float) -> float:
    """Wong's thrust of a track pair under uniform pressure at slip ``slip`` (N)."""
    if slip <= 0.0:
        return 0.0
    fmax = law.c * area + weight * law.tanphi
    return fmax * (1.0 - law.K / (slip * length) * (1.0 - math.exp(-slip * length / law.K)))
