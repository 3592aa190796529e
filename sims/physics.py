"""The physics backend: a rigid chassis in pybullet whose tracks meet the soil through node forces.

Contact law (in the manner of Project Chrono's SCM terrain), per node along each track's contact
length and on its front and rear arcs, with the soil of ``sims/soil.py`` (Table IV by default):
- sinkage z from the analytic ground height (no ray casts for the ground);
- normal stress from Bekker's p = (kc/b + kphi) z^n on virgin soil, and from the unloading /
  reloading line where the soil was pressed before: the ground remembers its ruts (the deepest
  sinkage per 10 cm cell), so a second pass sinks less; plus node damping. The unloading line
  (stiff: Table IV's sinkage ratio of 0.05 makes it 20 times the loading slope) is capped at the
  stiffness the 100 Hz step integrates stably (a node's share of the mass must oscillate slower
  than one radian per step: k_u <= m / (16 nodes x area x dt^2) = 1.0e7 N/m^3 for Table III's
  vehicle), which Table IV's soil (k_u = 9.5e6) stays below;
- Janosi-Hanamoto shear tau = (c + sigma tan(phi)) (1 - exp(-|j| / K)), opposite to the
  shear displacement j, a 2-vector (along the track, across it) per node that accumulates the
  slip velocity of the belt on the ground and is carried backwards with the belt (fresh soil
  enters at the front), so that a steady slip i gives j = i x as in Wong's theory;
- motion resistance: Bekker's compaction resistance of the rut the leading node cuts (the work
  of pressing the soil from the rut depth ahead of the track to the track's sinkage);
- track arcs: two nodes on each end's arc (around the sprocket and the idler) touch the ground
  only where it rises (a step, a bump), so a step lower than the axle can be climbed;
- the drive: belt speed = drive-wheel speed x r within V_max and an acceleration limit, and the
  longitudinal force of each track capped at half the 500 kgf traction force; with ``[vehicle]
  sprocket_teeth`` set, the belt's speed at the ground follows the sprocket's polygon effect
  (docs/decisions.md item 19; off by default).

Bullet integrates the chassis (450 kg box) and detects contact with obstacles; gravity is
Bullet's. The chassis never collides with the ground body, which exists for sonar rays only.
On planes the contact law is linear along a track, so each track is summed in a plain loop over
its nodes with one force and one torque call per step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ingest.simrun import SimRecord
from sims._bullet import pb
from sims.geometry import Box, Circle, quat_from_matrix
from sims.record import PHYSICS_HZ, SIM_EPOCH_NS, Episode, Recorder, cone_angles, every, sonar_reading
from sims.scenario import Scenario
from sims.sensors import AttitudeFilter, Encoder
from sims.soil import SoilLaw
from sims.terrain import PlaneTerrain, RoughTerrain, SpectralTerrain, Terrain, frame_at
from workbench.core import stability
from workbench.core.config import Config, G, signed_slope
from workbench.core.controller import Controller, Observation
from workbench.core.errors import ScenarioError
from workbench.core.expert import ExpertController
from workbench.core.frames import rpy_of_quat

NODES_PER_TRACK = 8
ARC_DEG = (35.0, 65.0)  # nodes on each end's arc, at these angles from the bottom
RUT_CELL = 0.1  # m: the ground remembers its deepest sinkage per cell of this size
DRIVE_MASS_KG = 50.0  # the drive's rotating parts as a mass at the belt (an assumption)
RAYS_PER_CONE = 5
HALF_HEIGHT = 0.3  # chassis box half height; the track bottom is at -HALF_HEIGHT in the body frame
NODE_DAMPING = 600.0  # N s/m per node, normal
SHEAR_DAMPING = 150.0  # N s/m per node, tangential, while a belt is (nearly) stopped
ROLLOVER_DEG = 60.0
CONTACT_MARGIN = 2.0  # m: clearance is measured up to this distance (further = inf)
STALL_BACK_M = 2.0  # sliding back this far along the course ends the run as a stall
SETTLE_S = 2.0  # s: on rough ground the parked vehicle comes to rest on the soil before a run starts


@dataclass
class TrackState:
    side: float  # +1 left, -1 right
    belt: float = 0.0  # belt speed, m/s (positive drives forward)
    jf: list[float] | None = None  # shear displacement along the track, per node (rear .. front)
    jl: list[float] | None = None  # across the track
    phase: float = 0.0  # where the engaged tooth is, a fraction of one pitch (the polygon effect)


def quat_to_matrix(q: tuple[float, float, float, float]) -> list[float]:
    return list(pb.getMatrixFromQuaternion(q))


class TrackedVehicle:
    """The chassis body and the soil forces of its two tracks."""

    def __init__(
        self,
        client: int,
        config: Config,
        terrain: Terrain,
        pos: tuple[float, float, float],
        orn: tuple[float, float, float, float],
        phases: tuple[float, float],
    ) -> None:
        v, s = config.vehicle, config.soil
        self.client = client
        self.cfg = config
        self.terrain = terrain
        half = [0.5 * v.chassis_length_m, 0.5 * v.body_width_m, HALF_HEIGHT]
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, physicsClientId=client)
        self.body = pb.createMultiBody(v.mass_kg, shape, -1, pos, orn, physicsClientId=client)
        pb.changeDynamics(
            self.body,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            activationState=pb.ACTIVATION_STATE_DISABLE_SLEEPING,
            physicsClientId=client,
        )
        n = NODES_PER_TRACK
        self.dx = v.track_contact_length_m / n
        self.xs = [-0.5 * v.track_contact_length_m + (i + 0.5) * self.dx for i in range(n)]
        # (index, x) of the nodes downstream: front to rear when the belt drives forward
        self.downstream = (
            [(i, self.xs[i]) for i in reversed(range(n))],  # belt >= 0
            [(i, self.xs[i]) for i in range(n)],  # belt < 0
        )
        self.area = (v.body_width_m - v.gauge_m) * self.dx
        self.half_gauge = 0.5 * v.gauge_m
        self.law = SoilLaw.of(config)
        self.c = s.cohesion_pa
        self.tanphi = math.tan(math.radians(s.friction_angle_deg))
        self.K = s.shear_modulus_m
        # arc nodes (x, z above the track bottom, area), front and rear: radius half the track height
        rad = 0.5 * v.track_height_m
        arc_len = rad * math.radians(30.0)
        self.arcs = [
            (
                sgn * (0.5 * v.track_contact_length_m + rad * math.sin(math.radians(a))),
                rad * (1 - math.cos(math.radians(a))),
                arc_len * (v.body_width_m - v.gauge_m),
            )
            for sgn in (1.0, -1.0)
            for a in ARC_DEG
        ]
        self.ruts: dict[float, float] = {}  # cell key (ix * 1e6 + iy) -> deepest sinkage
        # The unloading line's slope, capped where the step could no longer integrate it: a
        # node (its share of the mass on its spring) must oscillate slower than 1 rad per step.
        dt = 1.0 / PHYSICS_HZ
        self.ku_max = v.mass_kg / (2 * n) / (dt * dt * self.area)
        self.last_resistance = [0.0, 0.0]
        self.radius = config.drive_wheel_radius_m
        self.v_max = v.v_max_mps
        self.a_max = v.belt_accel_mps2
        self.f_track_max = 0.5 * v.traction_force_n
        self.tracks = [
            TrackState(side, jf=[0.0] * n, jl=[0.0] * n, phase=ph) for side, ph in zip((1.0, -1.0), phases, strict=True)
        ]
        # The sprocket's polygon (chordal) effect: a belt on z teeth leaves the sprocket at
        # omega R cos(theta), theta sweeping [-pi/z, pi/z] once a pitch p = 2 R sin(pi/z); R is
        # the pitch radius whose mean belt speed is omega r. The two belts start at seeded phases.
        self.teeth = v.sprocket_teeth
        tooth = math.pi / self.teeth if self.teeth else 0.0  # half the angle of one tooth
        self.chord_half = tooth
        self.chord_mean = math.sin(tooth) / tooth if self.teeth else 1.0
        self.pitch = 2.0 * self.radius / self.chord_mean * math.sin(tooth)
        self.planar = isinstance(terrain, PlaneTerrain)
        self.last_track_force = [0.0, 0.0]

    def set_belts(self, speed: float) -> None:
        for tr in self.tracks:
            tr.belt = speed

    def step(
        self,
        cmd_l: float,
        cmd_r: float,
        dt: float,
        pos: tuple[float, ...],
        rot: list[float],
        lin: tuple[float, ...],
        ang: tuple[float, ...],
    ) -> None:
        """Apply this step's soil forces for drive-wheel commands (rad/s), given the body state."""
        r = self.radius
        dv = self.a_max * dt
        for tr, cmd in zip(self.tracks, (cmd_l, cmd_r), strict=True):
            target = max(-self.v_max, min(self.v_max, cmd * r))
            tr.belt += max(-dv, min(dv, target - tr.belt))
        # Body axes in the world (rot is row-major world-from-body).
        ex = (rot[0], rot[3], rot[6])
        ey = (rot[1], rot[4], rot[7])
        ez = (rot[2], rot[5], rot[8])
        fx = fy = fz = 0.0
        tx = ty = tz = 0.0
        law, area, c, tanphi, K = self.law, self.area, self.c, self.tanphi, self.K
        kb, nb, ratio = law.k, law.n, law.sinkage_ratio
        linear = nb == 1.0
        ku_max = self.ku_max
        ruts = self.ruts
        inv_cell = 1.0 / RUT_CELL
        dxn = self.dx
        wx, wy, wz = ang
        for ti, tr in enumerate(self.tracks):
            belt = tr.belt  # at the ground: with the polygon effect where the sprocket has teeth
            if self.teeth:
                tr.phase = (tr.phase + belt * dt / self.pitch) % 1.0
                theta = (2.0 * tr.phase - 1.0) * self.chord_half
                belt *= math.cos(theta) / self.chord_mean
            yb = tr.side * self.half_gauge
            zb = -HALF_HEIGHT
            # Node i at body (x_i, yb, zb): world offset r_i = r0 + x_i ex.
            r0 = (yb * ey[0] + zb * ez[0], yb * ey[1] + zb * ez[1], yb * ey[2] + zb * ez[2])
            # Ground normal and tangent basis at the track's middle.
            mx, my = pos[0] + r0[0], pos[1] + r0[1]
            _, nrm = self.terrain.height_normal(mx, my)
            nx, ny, nz = nrm
            d = ex[0] * nx + ex[1] * ny + ex[2] * nz
            f0, f1, f2 = ex[0] - d * nx, ex[1] - d * ny, ex[2] - d * nz
            fn = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2) or 1.0
            f0, f1, f2 = f0 / fn, f1 / fn, f2 / fn
            l0, l1, l2 = ny * f2 - nz * f1, nz * f0 - nx * f2, nx * f1 - ny * f0
            # Node velocity v_i = lin + w x r_i = v0 + x_i (w x ex); project on n, f, l.
            v0 = (lin[0] + wy * r0[2] - wz * r0[1], lin[1] + wz * r0[0] - wx * r0[2], lin[2] + wx * r0[1] - wy * r0[0])
            v1 = (wy * ex[2] - wz * ex[1], wz * ex[0] - wx * ex[2], wx * ex[1] - wy * ex[0])
            vn0 = v0[0] * nx + v0[1] * ny + v0[2] * nz
            vn1 = v1[0] * nx + v1[1] * ny + v1[2] * nz
            vf0 = v0[0] * f0 + v0[1] * f1 + v0[2] * f2 - belt
            vf1 = v1[0] * f0 + v1[1] * f1 + v1[2] * f2
            vl0 = v0[0] * l0 + v0[1] * l1 + v0[2] * l2
            vl1 = v1[0] * l0 + v1[1] * l1 + v1[2] * l2
            vfwd = v0[0] * f0 + v0[1] * f1 + v0[2] * f2  # ground speed of the track along itself
            # Sinkage: signed distance of each node below the ground, along the normal.
            px0, py0, pz0 = pos[0] + r0[0], pos[1] + r0[1], pos[2] + r0[2]
            jf, jl = tr.jf, tr.jl
            assert jf is not None and jl is not None
            adv = belt * dt / dxn
            # Viscous shear damping only holds a (nearly) parked track still; a moving belt is
            # damped by the renewal of its soil contact, and extra damping would add traction.
            damp = SHEAR_DAMPING if abs(belt) < 0.05 else 0.0
            sn = sf = sl = 0.0  # sums of the node forces (n, f, l)
            # off a plane each node pushes along its own ground normal: the sums of those vectors
            vnx = vny = vnz = 0.0  # sum of fnode n_i
            mnx = mny = mnz = 0.0  # sum of x_i fnode n_i
            lnx, lny, lnz = nx, ny, nz
            xn = xf = xl = 0.0  # sums of x_i times the node forces
            lead, lead_x = 0.0, 0.0  # the leading node's sinkage and position
            planar = self.planar
            ex0, ex1 = ex[0], ex[1]
            a = abs(adv)
            cx0, cy0 = px0 * inv_cell, py0 * inv_cell
            cex0, cex1 = ex0 * inv_cell, ex1 * inv_cell
            if planar:
                h0, _ = self.terrain.height_normal(px0, py0)
                dz0 = (pz0 - h0) * nz
                gx, gy = (-nx / nz, -ny / nz) if nz > 1e-6 else (0.0, 0.0)
                dz1 = (ex[2] - gx * ex[0] - gy * ex[1]) * nz
            moving = belt != 0.0
            up_f = up_l = 0.0  # the upstream node's shear, as this step left it (none for the first)
            for idx, (i, x) in enumerate(self.downstream[belt < 0]):
                if planar:
                    depth = -(dz0 + dz1 * x)
                else:
                    px, py, pz = px0 + x * ex[0], py0 + x * ex[1], pz0 + x * ex[2]
                    h, n_loc = self.terrain.height_normal(px, py)
                    depth = (h - pz) * n_loc[2]
                    lnx, lny, lnz = n_loc
                if depth <= 0.0:
                    jf[i] = jl[i] = up_f = up_l = 0.0
                    continue
                vn = vn0 + vn1 * x
                # Bekker with plastic sinkage: the deepest sinkage this cell has seen
                cell = (cx0 + x * cex0) // 1.0 * 1e6 + (cy0 + x * cex1) // 1.0
                zu = ruts.get(cell, 0.0)
                if depth >= zu:
                    sigma = kb * depth if linear else kb * depth**nb
                    ruts[cell] = depth
                elif ratio > 0.0:
                    pu = kb * zu if linear else kb * zu**nb
                    sigma = max(0.0, pu - min(pu / (ratio * zu), ku_max) * (zu - depth))
                else:
                    sigma = 0.0
                if idx == 0:
                    lead, lead_x = depth, x
                fnode = sigma * area - NODE_DAMPING * vn
                if fnode <= 0.0:
                    jf[i] = jl[i] = up_f = up_l = 0.0
                    continue
                sf_v = vf0 + vf1 * x
                sl_v = vl0 + vl1 * x
                jf_i = jf[i] + sf_v * dt - a * (jf[i] - up_f)
                jl_i = jl[i] + sl_v * dt - a * (jl[i] - up_l)
                jf[i], jl[i] = jf_i, jl_i
                # The node stands for the middle of its cell: half-way from the upstream value
                # (the upwind scheme's j is that of the cell's far end).
                if moving:
                    ef, el = 0.5 * (jf_i + up_f), 0.5 * (jl_i + up_l)
                else:
                    ef, el = jf_i, jl_i
                up_f, up_l = jf_i, jl_i
                jm = math.sqrt(ef * ef + el * el)
                ff = fl = 0.0
                if jm > 1e-12:
                    tau = (c + (fnode / area) * tanphi) * (1.0 - math.exp(-jm / K))
                    scale = -tau * area / jm
                    ff, fl = scale * ef, scale * el
                ff -= damp * sf_v
                fl -= damp * sl_v
                if planar:
                    sn += fnode
                    xn += x * fnode
                else:
                    vnx += fnode * lnx
                    vny += fnode * lny
                    vnz += fnode * lnz
                    mnx += x * fnode * lnx
                    mny += x * fnode * lny
                    mnz += x * fnode * lnz
                sf += ff
                sl += fl
                xf += x * ff
                xl += x * fl
            # Compaction resistance: cutting the rut from the depth ahead of the leading node.
            if lead > 0.0:
                xa = lead_x + (RUT_CELL if (belt if abs(belt) > 1e-6 else vfwd) >= 0 else -RUT_CELL)
                ahead = (cx0 + xa * cex0) // 1.0 * 1e6 + (cy0 + xa * cex1) // 1.0
                z0 = min(ruts.get(ahead, 0.0), lead)
                res = law.b * kb * (lead ** (nb + 1.0) - z0 ** (nb + 1.0)) / (nb + 1.0)
                rf = -res * math.tanh(vfwd / 0.05)
                sf += rf
                self.last_resistance[ti] = res
            # Arc nodes: normal force only, where the ground rises into the track's ends.
            for ax, az, a_area in self.arcs:
                if self.planar:
                    depth = -(dz0 + dz1 * ax) - az * (ez[0] * nx + ez[1] * ny + ez[2] * nz)
                else:
                    px = px0 + ax * ex[0] + az * ez[0]
                    py = py0 + ax * ex[1] + az * ez[1]
                    pz = pz0 + ax * ex[2] + az * ez[2]
                    h, n_loc = self.terrain.height_normal(px, py)
                    depth = (h - pz) * n_loc[2]
                    lnx, lny, lnz = n_loc
                if depth <= 0.0:
                    continue
                fa = kb * depth * a_area - NODE_DAMPING * (vn0 + vn1 * ax)
                if fa > 0.0:
                    if planar:
                        sn += fa
                        xn += ax * fa
                    else:
                        vnx += fa * lnx
                        vny += fa * lny
                        vnz += fa * lnz
                        mnx += ax * fa * lnx
                        mny += ax * fa * lny
                        mnz += ax * fa * lnz
            # The drive cannot push harder than its share of the traction force.
            if abs(sf) > self.f_track_max:
                # ... and where the soil asks for more, the sprocket cannot hold its speed: the
                # excess decelerates the drive's rotating mass (the encoder sees it)
                tr.belt -= math.copysign((abs(sf) - self.f_track_max) / DRIVE_MASS_KG * dt, sf)
                s_cap = self.f_track_max / abs(sf)
                sf *= s_cap
                xf *= s_cap
            self.last_track_force[ti] = sf
            # Force and torque of this track in the world: F = sn n + sf f + sl l.
            if planar:
                vnx, vny, vnz = sn * nx, sn * ny, sn * nz
                mnx, mny, mnz = xn * nx, xn * ny, xn * nz
            Fx = vnx + sf * f0 + sl * l0
            Fy = vny + sf * f1 + sl * l1
            Fz = vnz + sf * f2 + sl * l2
            Mx = mnx + xf * f0 + xl * l0
            My = mny + xf * f1 + xl * l1
            Mz = mnz + xf * f2 + xl * l2
            fx, fy, fz = fx + Fx, fy + Fy, fz + Fz
            # torque = r0 x F + ex x (sum x_i F_i)
            tx += r0[1] * Fz - r0[2] * Fy + ex[1] * Mz - ex[2] * My
            ty += r0[2] * Fx - r0[0] * Fz + ex[2] * Mx - ex[0] * Mz
            tz += r0[0] * Fy - r0[1] * Fx + ex[0] * My - ex[1] * Mx
        pb.applyExternalForce(self.body, -1, (fx, fy, fz), pos, pb.WORLD_FRAME, physicsClientId=self.client)
        pb.applyExternalTorque(self.body, -1, (tx, ty, tz), pb.WORLD_FRAME, physicsClientId=self.client)


class World:
    """A pybullet client holding the ground (for rays), the obstacles and the vehicle."""

    def __init__(self, scenario: Scenario, terrain: Terrain, config: Config) -> None:
        self.client = pb.connect(pb.DIRECT)
        cid = self.client
        pb.setGravity(0, 0, -G, physicsClientId=cid)
        pb.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=cid)
        pb.setPhysicsEngineParameter(numSolverIterations=10, physicsClientId=cid)
        self.terrain = terrain
        self.ground = self._ground(terrain)
        self.obstacles = [self._obstacle(o, terrain) for o in scenario.obstacles]
        x, y, z = terrain.surface_to_world(0.0, 0.0)
        rot = frame_at(terrain, x, y, 0.0)
        static = SoilLaw.of(config).sinkage(
            config.vehicle.mass_kg
            * G
            / (2 * (config.vehicle.body_width_m - config.vehicle.gauge_m) * config.vehicle.track_contact_length_m)
        )
        centre = np.array([x, y, z]) + rot[:, 2] * (HALF_HEIGHT - static)
        orn = _quat(rot)
        phases = np.random.default_rng([scenario.seed, 23]).random(2)  # the two belts' tooth phases
        self.vehicle = TrackedVehicle(
            cid,
            config,
            terrain,
            (float(centre[0]), float(centre[1]), float(centre[2])),
            orn,
            (float(phases[0]), float(phases[1])),
        )
        pb.setCollisionFilterPair(self.vehicle.body, self.ground, -1, -1, 0, physicsClientId=cid)
        for ob in self.obstacles:
            if pb.getClosestPoints(self.vehicle.body, ob, 0.0, physicsClientId=cid):
                self.close()
                raise ScenarioError(f"scenario {scenario.name}: an obstacle overlaps the start pose; move it")
        if isinstance(terrain, SpectralTerrain | RoughTerrain):
            self._settle()

    def _settle(self) -> None:
        """Let the parked vehicle come to rest on uneven ground; the run starts from there.

        The start pose follows the ground's normal at one point and sits at the static sinkage of
        level ground. On rough ground that leaves parts of the tracks above the soil and parts
        buried, and a run started there began with the chassis dropping onto the soil: on some
        class E roughness seeds a roll acceleration of 24 rad/s^2 in the first 0.1 s, judged an
        instability. On a plane, and on the test ramp's level run-in, that pose already is the
        static equilibrium, and those runs are left as they were.
        """
        cid, veh = self.client, self.vehicle
        for _ in range(round(SETTLE_S * PHYSICS_HZ)):
            pos, orn = pb.getBasePositionAndOrientation(veh.body, physicsClientId=cid)
            lin, ang = pb.getBaseVelocity(veh.body, physicsClientId=cid)
            veh.step(0.0, 0.0, 1.0 / PHYSICS_HZ, pos, quat_to_matrix(orn), lin, ang)
            pb.stepSimulation(physicsClientId=cid)

    def _ground(self, terrain: Terrain) -> int:
        cid = self.client
        if isinstance(terrain, PlaneTerrain):
            _, n = terrain.height_normal(0.0, 0.0)
            shape = pb.createCollisionShape(pb.GEOM_PLANE, planeNormal=n, physicsClientId=cid)
            return pb.createMultiBody(0, shape, -1, (0, 0, 0), physicsClientId=cid)
        heights, x0, y0, cell = terrain.grid()
        rows, cols = heights.shape
        hmin, hmax = float(heights.min()), float(heights.max())
        shape = pb.createCollisionShape(
            pb.GEOM_HEIGHTFIELD,
            meshScale=[cell, cell, 1.0],
            heightfieldData=heights.ravel().tolist(),
            numHeightfieldRows=cols,
            numHeightfieldColumns=rows,
            physicsClientId=cid,
        )
        # Bullet centres a heightfield on its bounding box: shift by the centre of the grid.
        centre = (x0 + 0.5 * (cols - 1) * cell, y0 + 0.5 * (rows - 1) * cell, 0.5 * (hmin + hmax))
        return pb.createMultiBody(0, shape, -1, centre, physicsClientId=cid)

    def _obstacle(self, ob: Box | Circle, terrain: Terrain) -> int:
        cid = self.client
        x, y, z = terrain.surface_to_world(ob.cx, ob.cy)
        yaw = ob.yaw if isinstance(ob, Box) else 0.0
        rot = frame_at(terrain, x, y, yaw)
        if isinstance(ob, Circle):
            shape = pb.createCollisionShape(pb.GEOM_CYLINDER, radius=ob.r, height=ob.height, physicsClientId=cid)
        elif ob.kind == "rock":
            # A rock: its footprint's corners at the bottom, a narrower jittered top, a few
            # random points between; the convex hull of them.
            rng = np.random.default_rng([int(abs(ob.cx) * 1000), int(abs(ob.cy) * 1000)])
            half = np.array([ob.hx, ob.hy, 0.5 * ob.height])
            corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
            corners[corners[:, 2] > 0, :2] *= rng.uniform(0.6, 0.85, (4, 1))
            pts = np.vstack([corners, rng.uniform(-0.8, 0.8, (8, 3))]) * half
            shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=pts.tolist(), physicsClientId=cid)
        else:
            shape = pb.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[ob.hx, ob.hy, 0.5 * ob.height], physicsClientId=cid
            )
        centre = np.array([x, y, z]) + rot[:, 2] * 0.5 * ob.height
        return pb.createMultiBody(0, shape, -1, centre.tolist(), _quat(rot), physicsClientId=cid)

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(self.client)
            self.client = -1


def _quat(rot: np.ndarray) -> tuple[float, float, float, float]:
    from sims.geometry import quat_from_matrix  # noqa: PLC0415

    return quat_from_matrix(rot)


def _cross(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _add(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float]:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@dataclass(frozen=True)
class Mounting:
    """Rotation of the IMU's sensor frame relative to base_link (vectors are expressed in it)."""

    m: tuple[float, ...]  # row-major sensor-from-base_link

    @staticmethod
    def of(roll_deg: float, pitch_deg: float, yaw_deg: float) -> Mounting:
        cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
        cp, sp = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
        cy, sy = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        # base_link-from-sensor = Rz(yaw) Ry(pitch) Rx(roll); its transpose maps into the sensor.
        r = (
            (cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
            (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
            (-sp, cp * sr, cp * cr),
        )
        return Mounting(tuple(r[j][i] for i in range(3) for j in range(3)))

    def apply(self, v: tuple[float, ...]) -> tuple[float, float, float]:
        m = self.m
        return (
            m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
            m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
            m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
        )


def _body(v: tuple[float, ...], rot: list[float]) -> tuple[float, float, float]:
    """World vector -> body frame (rot row-major world-from-body)."""
    return (
        rot[0] * v[0] + rot[3] * v[1] + rot[6] * v[2],
        rot[1] * v[0] + rot[4] * v[1] + rot[7] * v[2],
        rot[2] * v[0] + rot[5] * v[1] + rot[8] * v[2],
    )


def run_physics(
    scenario: Scenario, terrain: Terrain, config: Config | None = None, controller: Controller | None = None
) -> SimRecord:
    """Run one closed-loop episode on the physics prototype and return its record."""
    cfg = config or Config()
    ctl = controller or ExpertController(cfg)
    world = World(scenario, terrain, cfg)
    try:
        return _episode(world, scenario, cfg, ctl)
    finally:
        world.close()


def _episode(world: World, scenario: Scenario, cfg: Config, ctl: Controller) -> SimRecord:
    cid = world.client
    veh = world.vehicle
    body = veh.body
    rng = np.random.default_rng([scenario.seed, scenario.condition, 11])
    dt = 1.0 / PHYSICS_HZ
    dt_ns = 1_000_000_000 // PHYSICS_HZ
    r = cfg.drive_wheel_radius_m
    groups = cfg.sensors.sonar.groups()
    imu = cfg.sensors.imu
    every_imu = every(imu.rate_hz)
    every_sonar = [every(g.rate_hz) for g in groups]
    every_wheel = every(cfg.sensors.wheel_rate_hz)
    every_odom = every(cfg.sensors.odom_rate_hz)
    every_ctl = every(cfg.expert.control_rate_hz)
    # Sonar rays in the chassis frame (constant inputs): starts just outside the front face.
    froms: list[list[float]] = []
    tos: list[list[float]] = []
    ray_group: list[int] = []
    for g, grp in enumerate(groups):
        # A cone: a horizontal fan across the beam width, plus its upper and lower edges.
        half = math.radians(0.5 * grp.beam_width_deg)
        dirs = [(a, 0.0) for a in cone_angles(grp, RAYS_PER_CONE)] + [
            (math.radians(grp.yaw_deg), e) for e in (-half, half)
        ]
        sx, sy, sz = max(grp.x_m, 0.5 * cfg.vehicle.chassis_length_m) + 0.02, grp.y_m, grp.z_m - HALF_HEIGHT
        reach = grp.max_range_m * 1.05
        for yaw_a, elev in dirs:
            froms.append([sx, sy, sz])
            tos.append(
                [
                    sx + reach * math.cos(elev) * math.cos(yaw_a),
                    sy + reach * math.cos(elev) * math.sin(yaw_a),
                    sz + reach * math.sin(elev),
                ]
            )
            ray_group.append(g)
    ray_len = [math.dist(f, t) for f, t in zip(froms, tos, strict=True)]
    sonar_due = sorted(set(every_sonar))

    speed0 = scenario.initial_speed_mps
    pos0, orn0 = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    rot0 = quat_to_matrix(orn0)
    v_init = (rot0[0] * speed0, rot0[3] * speed0, rot0[6] * speed0)
    pb.resetBaseVelocity(body, v_init, (0, 0, 0), physicsClientId=cid)
    veh.set_belts(speed0)
    cmd = (speed0 / r, speed0 / r)
    heading0 = math.atan2(rot0[3], rot0[0])
    r_wb = np.array(rot0).reshape(3, 3)
    q_sensor = quat_from_matrix(
        r_wb @ np.array(Mounting.of(imu.roll_deg, imu.pitch_deg, imu.yaw_deg).m).reshape(3, 3).T
    )
    ahrs = AttitudeFilter(q_sensor, imu.ahrs_gain)
    encoders = [Encoder(cfg.sensors.encoder_cpr), Encoder(cfg.sensors.encoder_cpr)]
    measured = (speed0 / r, speed0 / r)
    ctl.reset(heading0)
    slope_signed = _signed_slope(world.terrain)

    rec = Recorder(groups)
    latest = [math.inf] * 5
    gyro_hist: list[tuple[int, float, float, float]] = []
    last_accel = (0.0, 0.0, G)
    last_gyro = (0.0, 0.0, 0.0)
    last_dse = dse_max = tilt_max = 0.0
    min_clear = math.inf
    path = 0.0
    ended = "timeout"
    prev_lin = v_init
    prev_ang = (0.0, 0.0, 0.0)
    lever = (imu.x_m, imu.y_m, imu.z_m)
    mount = Mounting.of(imu.roll_deg, imu.pitch_deg, imu.yaw_deg)
    start_xy = pos0[:2]
    k = 0
    for k in range(int(scenario.timeout_s * PHYSICS_HZ) + 1):
        t_ns = SIM_EPOCH_NS + k * dt_ns
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        lin, ang = pb.getBaseVelocity(body, physicsClientId=cid)
        rot = quat_to_matrix(orn)

        if k % every_imu == 0:
            acc_w = ((lin[0] - prev_lin[0]) / dt, (lin[1] - prev_lin[1]) / dt, (lin[2] - prev_lin[2]) / dt + G)
            fb = _body(acc_w, rot)
            wb = _body(ang, rot)
            # Lever arm of the IMU mounting: a = a_c + alpha x r + w x (w x r), in base_link.
            ab = _body(((ang[0] - prev_ang[0]) / dt, (ang[1] - prev_ang[1]) / dt, (ang[2] - prev_ang[2]) / dt), rot)
            wxr = _cross(wb, lever)
            lev = _add(_cross(ab, lever), _cross(wb, wxr))
            fb = mount.apply(_add(fb, lev))
            wb = mount.apply(wb)
            na = rng.normal(0.0, imu.accel_noise_std, 3)
            nw = rng.normal(0.0, imu.gyro_noise_std, 3)
            last_accel = (
                fb[0] + na[0] + imu.accel_bias,
                fb[1] + na[1] + imu.accel_bias,
                fb[2] + na[2] + imu.accel_bias,
            )
            last_gyro = (wb[0] + nw[0] + imu.gyro_bias, wb[1] + nw[1] + imu.gyro_bias, wb[2] + nw[2] + imu.gyro_bias)
            q_est = ahrs.update(last_gyro, last_accel, every_imu * dt)
            rec.imu(t_ns, q_est, last_gyro, last_accel)
            gyro_hist.append((t_ns, last_gyro[0], last_gyro[1], last_gyro[2]))
            del gyro_hist[:-5]
            if len(gyro_hist) == 5:  # evenly spaced samples: the least-squares slope's fixed weights
                h0, h1, _, h3, h4 = gyro_hist
                inv = 1e9 / (10.0 * (h4[0] - h0[0]) / 4.0)
                alpha = (
                    (2.0 * (h4[1] - h0[1]) + h3[1] - h1[1]) * inv,
                    (2.0 * (h4[2] - h0[2]) + h3[2] - h1[2]) * inv,
                    (2.0 * (h4[3] - h0[3]) + h3[3] - h1[3]) * inv,
                )
            else:
                ts = [(h[0] - t_ns) / 1e9 for h in gyro_hist]
                a0, a1, a2 = stability.slopes_of(
                    ts, [[h[1] for h in gyro_hist], [h[2] for h in gyro_hist], [h[3] for h in gyro_hist]]
                )
                alpha = (a0, a1, a2)
            last_dse = stability.dse_sample(last_accel, alpha, slope_signed, cfg.stability, cfg.vehicle)
            dse_max = max(dse_max, last_dse)
            roll = math.atan2(rot[7], rot[8])
            pitch = -math.asin(max(-1.0, min(1.0, rot[6])))
            tilt_max = max(tilt_max, abs(roll), abs(pitch))
        prev_lin, prev_ang = lin, ang

        if any(k % e == 0 for e in sonar_due):
            hits = pb.rayTestBatch(froms, tos, parentObjectUniqueId=body, parentLinkIndex=-1, physicsClientId=cid)
            best = [math.inf] * 5
            for j, h in enumerate(hits):
                if h[0] >= 0:
                    g = ray_group[j]
                    best[g] = min(best[g], h[2] * ray_len[j])
            for g, grp in enumerate(groups):
                if k % every_sonar[g] == 0:
                    latest[g] = sonar_reading(best[g], grp, rng)
                    rec.sonar(g, t_ns, latest[g])

        if k % every_ctl == 0:
            # what the vehicle knows: the attitude filter's estimate and the encoders' speeds
            roll, pitch, yaw = rpy_of_quat(*ahrs.q)
            ranges = (latest[0], latest[1], latest[2], latest[3], latest[4])
            wheels = measured
            obs = Observation(t_ns, ranges, roll, pitch, yaw, slope_signed, last_accel, last_gyro, wheels, last_dse)
            out = ctl.step(obs)
            cmd = (out.omega_l, out.omega_r)
            rec.command(t_ns, out, ranges)

        if k % every_wheel == 0:
            ts_w = k * dt
            measured = (encoders[0].sample(ts_w), encoders[1].sample(ts_w)) if k else measured
            rec.wheels(t_ns, measured[0], measured[1])
        if k % every_odom == 0:
            rec.odom(t_ns, (pos[0], pos[1], pos[2]), (orn[0], orn[1], orn[2], orn[3]), _body(lin, rot), _body(ang, rot))
            for ob in world.obstacles:
                pts = pb.getClosestPoints(body, ob, CONTACT_MARGIN, physicsClientId=cid)
                if pts:
                    min_clear = min(min_clear, *(p[8] for p in pts))
            if min_clear <= 0.0:
                ended = "collision"
                break
            if math.degrees(tilt_max) > ROLLOVER_DEG:
                ended = "rollover"
                break
        progress = (pos[0] - start_xy[0]) * math.cos(heading0) + (pos[1] - start_xy[1]) * math.sin(heading0)
        if progress >= scenario.goal_x_m:
            ended = "success"
            break
        if progress < -STALL_BACK_M:
            ended = "stall"
            break

        veh.step(cmd[0], cmd[1], dt, pos, rot, lin, ang)
        encoders[0].advance(veh.tracks[0].belt / r, dt)
        encoders[1].advance(veh.tracks[1].belt / r, dt)
        pb.stepSimulation(physicsClientId=cid)
        path += math.sqrt(lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2) * dt

    pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    lateral = -(pos[0] - start_xy[0]) * math.sin(heading0) + (pos[1] - start_xy[1]) * math.cos(heading0)
    ep = Episode(ended, min_clear, dse_max, math.degrees(tilt_max), k * dt, path, lateral)
    return rec.finish(scenario, cfg, slope_signed, ep, ROLLOVER_DEG)


def _signed_slope(terrain: Terrain) -> float:
    base = getattr(terrain, "base", terrain)
    return signed_slope(getattr(base, "kind", "flat"), getattr(base, "slope_deg", 0.0))
