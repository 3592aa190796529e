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
The node loop is ``sims/contact.py``'s ``soil_step``, compiled with numba (one call a step, then
one force and one torque call): the same floats as its Python source, at a tenth of the cost.
On planes it computes the ground itself; elsewhere this module asks the terrain for the height
and normal under every node first (``sims.terrain.ground_at``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ingest.simrun import SimRecord
from sims._bullet import pb
from sims.contact import BELT, PHASE, RESISTANCE, TRACK_COLUMNS, RutMap, contact_params, contact_points, soil_step
from sims.episode import run_episode
from sims.geometry import Box, Circle, quat_from_matrix
from sims.record import PHYSICS_HZ, cone_angles
from sims.scenario import Scenario
from sims.sensors import DRAWS, AttitudeFilter, Encoder, ImuNoise, imu_reading, rays_that_may_hit, to_body
from sims.soil import SoilLaw
from sims.terrain import PlaneTerrain, RoughTerrain, SpectralTerrain, Terrain, frame_at, ground_at
from workbench.core import stability
from workbench.core.config import Config, G, signed_slope
from workbench.core.controller import Controller
from workbench.core.errors import ScenarioError
from workbench.core.expert import ExpertController
from workbench.core.frames import rpy_of_quat
from workbench.core.motor import Motor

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
SPHERE_SLACK = 0.2  # m: more than Bullet's collision margins add to a shape (clearance queries, rays)
STALL_BACK_M = 2.0  # sliding back this far along the course ends the run as a stall
SETTLE_S = 2.0  # s: on rough ground the parked vehicle comes to rest on the soil before a run starts


def quat_to_matrix(q: tuple[float, float, float, float]) -> tuple[float, ...]:
    """Row-major world-from-body rotation of a quaternion (x, y, z, w)."""
    return pb.getMatrixFromQuaternion(q)


def _arc_nodes(config: Config) -> np.ndarray:
    """The track's arc nodes (x, z above the track bottom, area), front and rear."""
    v = config.vehicle
    rad = 0.5 * v.track_height_m
    arc_len = rad * math.radians(30.0)
    return np.array(
        [
            (
                sgn * (0.5 * v.track_contact_length_m + rad * math.sin(math.radians(a))),
                rad * (1 - math.cos(math.radians(a))),
                arc_len * (v.body_width_m - v.gauge_m),
            )
            for sgn in (1.0, -1.0)
            for a in ARC_DEG
        ]
    )


def _contact_params(config: Config, terrain: Terrain, dx: float, area: float) -> np.ndarray:
    """The contact kernel's constants: the soil law, the drive (motor or rate limit) and the
    sprocket's polygon."""
    v = config.vehicle
    n = NODES_PER_TRACK
    law = SoilLaw.of(config)
    # The sprocket's polygon (chordal) effect: a belt on z teeth leaves the sprocket at
    # omega R cos(theta), theta sweeping [-pi/z, pi/z] once a pitch p = 2 R sin(pi/z); R is
    # the pitch radius whose mean belt speed is omega r. The two belts start at seeded phases.
    radius = config.drive_wheel_radius_m
    teeth = v.sprocket_teeth
    tooth = math.pi / teeth if teeth else 0.0  # half the angle of one tooth
    chord_mean = math.sin(tooth) / tooth if teeth else 1.0
    dt = 1.0 / PHYSICS_HZ
    motor = Motor.of(config)
    gx, gy = terrain.grad if isinstance(terrain, PlaneTerrain) else (0.0, 0.0)
    return contact_params(
        radius=radius,
        v_max=v.v_max_mps,
        a_max=v.belt_accel_mps2,
        dx=dx,
        area=area,
        half_gauge=0.5 * v.gauge_m,
        half_height=HALF_HEIGHT,
        c=law.c,
        tanphi=law.tanphi,
        K=law.K,
        kb=law.k,
        nb=law.n,
        ratio=law.sinkage_ratio,
        b=law.b,
        # The unloading line's slope, capped where the step could no longer integrate it: a
        # node (its share of the mass on its spring) must oscillate slower than 1 rad per step.
        ku_max=v.mass_kg / (2 * n) / (dt * dt * area),
        f_track_max=0.5 * v.traction_force_n,
        teeth=teeth,
        chord_half=tooth,
        chord_mean=chord_mean,
        pitch=2.0 * radius / chord_mean * math.sin(tooth),
        rut_cell=RUT_CELL,
        node_damping=NODE_DAMPING,
        shear_damping=SHEAR_DAMPING,
        drive_mass=DRIVE_MASS_KG,
        plane_gx=gx,
        plane_gy=gy,
        motor=1.0 if config.motor.model == "dc" else 0.0,
        m_eq=motor.m_eq,
        f_current=motor.force_per_amp * motor.current_limit,
        f_volt=motor.force_per_amp * motor.voltage / motor.resistance,
        v_noload=motor.no_load_speed_mps,
        link_height=v.track_link_height_m if teeth else 0.0,
    )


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
        v = config.vehicle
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
        dx = v.track_contact_length_m / n
        self.xs = np.array([-0.5 * v.track_contact_length_m + (i + 0.5) * dx for i in range(n)])
        area = (v.body_width_m - v.gauge_m) * dx
        self.arcs = _arc_nodes(config)
        self.params = _contact_params(config, terrain, dx, area)
        self.planar = isinstance(terrain, PlaneTerrain)
        self.half_gauge = 0.5 * v.gauge_m
        # The state of the two tracks, one row each (left, right; columns in sims.contact): belt
        # speed at the sprocket (m/s, positive drives forward), the engaged tooth's place in its
        # pitch, this step's compaction resistance and longitudinal soil force (N), and the
        # shear displacement per node along and across the track.
        self.tracks = np.zeros((2, TRACK_COLUMNS + 2 * n))
        self.tracks[:, PHASE] = phases
        self.rut_map = RutMap(per_step=2 * n)  # a step adds at most one cell per node
        self._no_ground = np.zeros((2, 0, 4))

    @property
    def belts(self) -> np.ndarray:
        """Belt speeds (m/s), left and right."""
        return self.tracks[:, BELT]

    @property
    def last_resistance(self) -> np.ndarray:
        """Each track's compaction resistance in the last step (N)."""
        return self.tracks[:, RESISTANCE]

    @property
    def ruts(self) -> dict[float, float]:
        """The rut map: cell key (ix * 1e6 + iy) -> the deepest sinkage seen there (m)."""
        return self.rut_map.as_dict()

    def set_belts(self, speed: float) -> None:
        self.belts[:] = speed

    def step(
        self,
        cmd_l: float,
        cmd_r: float,
        dt: float,
        pos: tuple[float, ...],
        rot: tuple[float, ...],
        lin: tuple[float, ...],
        ang: tuple[float, ...],
    ) -> None:
        """Apply this step's soil forces for drive-wheel commands (rad/s), given the body state
        (``rot`` row-major world-from-body)."""
        if self.planar:
            ground = self._no_ground
        else:  # the terrain where the tracks meet it (sims.contact computes the rest)
            ground = ground_at(self.terrain, contact_points(self.half_gauge, HALF_HEIGHT, pos, rot, self.xs, self.arcs))
        fx, fy, fz, tx, ty, tz, added = soil_step(
            self.params,
            cmd_l,
            cmd_r,
            dt,
            pos,
            rot,
            lin,
            ang,
            self.tracks,
            self.xs,
            self.arcs,
            self.rut_map.table,
            ground,
        )
        self.rut_map.grew(added)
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
        # Bounding spheres (centre x, y, z, radius) of the obstacles, and the vehicle's radius
        # about its centre: the shortcuts of the episode's clearance queries and sonar rays.
        self.obstacle_spheres = np.array(
            [
                (*pb.getBasePositionAndOrientation(b, physicsClientId=cid)[0], _reach(o))
                for b, o in zip(self.obstacles, scenario.obstacles, strict=True)
            ]
        ).reshape(-1, 4)
        v = config.vehicle
        self.vehicle_reach = math.sqrt((0.5 * v.chassis_length_m) ** 2 + (0.5 * v.body_width_m) ** 2 + HALF_HEIGHT**2)
        x, y, z = terrain.surface_to_world(0.0, 0.0)
        rot = frame_at(terrain, x, y, 0.0)
        static = SoilLaw.of(config).sinkage(
            config.vehicle.mass_kg
            * G
            / (2 * (config.vehicle.body_width_m - config.vehicle.gauge_m) * config.vehicle.track_contact_length_m)
        )
        centre = np.array([x, y, z]) + rot[:, 2] * (HALF_HEIGHT - static)
        orn = quat_from_matrix(rot)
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
        return pb.createMultiBody(0, shape, -1, centre.tolist(), quat_from_matrix(rot), physicsClientId=cid)

    def close(self) -> None:
        if self.client >= 0:
            pb.disconnect(self.client)
            self.client = -1


def _reach(ob: Box | Circle) -> float:
    """Radius of a sphere about the obstacle's centre that holds its shape (a rock's hull lies
    inside its box)."""
    if isinstance(ob, Circle):
        return math.hypot(ob.r, 0.5 * ob.height)
    return math.sqrt(ob.hx * ob.hx + ob.hy * ob.hy + 0.25 * ob.height * ob.height)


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


def run_physics(
    scenario: Scenario, terrain: Terrain, config: Config | None = None, controller: Controller | None = None
) -> SimRecord:
    """Run one closed-loop episode on the physics prototype and return its record."""
    cfg = config or Config()
    ctl = controller or ExpertController(cfg)
    world = World(scenario, terrain, cfg)
    try:
        return run_episode(PhysicsBackend(world, scenario, cfg), scenario, cfg, ctl)
    finally:
        world.close()


class PhysicsBackend:
    """The pybullet prototype as an episode backend (sims/episode.py): the chassis and belts on
    soil, sensors from its state (an IMU with an attitude filter, sprocket encoders, sonar cones
    cast as rays), clearance from Bullet's closest points."""

    rollover_deg = ROLLOVER_DEG
    ends_on_rollover = True
    stall_back_m: float | None = STALL_BACK_M

    def __init__(self, world: World, scenario: Scenario, cfg: Config) -> None:
        self.world, self.cid, self.veh, self.body = world, world.client, world.vehicle, world.vehicle.body
        self.rng = np.random.default_rng([scenario.seed, scenario.condition, 11])
        self.r = cfg.drive_wheel_radius_m
        self.groups = cfg.sensors.sonar.groups()
        imu = cfg.sensors.imu
        self._rays(cfg)
        # Rays that provably hit nothing are not cast (sims.sensors.rays_that_may_hit): on a plane
        # the ground is known exactly; obstacles by their bounding spheres.
        self.plane = world.terrain.grad if isinstance(world.terrain, PlaneTerrain) else (math.nan, math.nan)
        speed0 = scenario.initial_speed_mps
        pos0, orn0 = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        rot0 = quat_to_matrix(orn0)
        v_init = (rot0[0] * speed0, rot0[3] * speed0, rot0[6] * speed0)
        pb.resetBaseVelocity(self.body, v_init, (0, 0, 0), physicsClientId=self.cid)
        self.veh.set_belts(speed0)
        self.heading0 = math.atan2(rot0[3], rot0[0])
        r_wb = np.array(rot0).reshape(3, 3)
        self.mount = Mounting.of(imu.roll_deg, imu.pitch_deg, imu.yaw_deg).m
        self.ahrs = AttitudeFilter(quat_from_matrix(r_wb @ np.array(self.mount).reshape(3, 3).T), imu.ahrs_gain)
        self.encoders = [Encoder(cfg.sensors.encoder_cpr), Encoder(cfg.sensors.encoder_cpr)]
        self.measured = (speed0 / self.r, speed0 / self.r)
        self.slope_signed = _signed_slope(world.terrain)
        self.gyro_hist: list[tuple[int, float, float, float]] = []
        self.lin: tuple[float, ...] = v_init
        self.ang: tuple[float, ...] = (0.0, 0.0, 0.0)
        self.lever = (imu.x_m, imu.y_m, imu.z_m)
        self.noise = ImuNoise(imu)
        self.start_xy = pos0[:2]
        # Beyond these squared distances between centres an obstacle has nothing within the margin.
        self.near = [
            (ob, x, y, z, (reach + world.vehicle_reach + CONTACT_MARGIN + SPHERE_SLACK) ** 2)
            for ob, (x, y, z, reach) in zip(world.obstacles, world.obstacle_spheres.tolist(), strict=True)
        ]

    def _rays(self, cfg: Config) -> None:
        """Sonar rays in the chassis frame (constant): a horizontal fan across each cone's beam
        width plus its upper and lower edges, starting just outside the front face."""
        froms: list[list[float]] = []
        tos: list[list[float]] = []
        self.ray_group: list[int] = []
        for g, grp in enumerate(self.groups):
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
                self.ray_group.append(g)
        self.froms, self.tos = froms, tos
        self.ray_len = [math.dist(f, t) for f, t in zip(froms, tos, strict=True)]
        self.ray_from, self.ray_to = np.array(froms), np.array(tos)

    def sense(self) -> None:
        self.prev_lin, self.prev_ang = self.lin, self.ang
        self.pos, self.orn = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        self.lin, self.ang = pb.getBaseVelocity(self.body, physicsClientId=self.cid)
        self.rot = quat_to_matrix(self.orn)

    def imu(self, t_ns: int, dt_s: float) -> tuple[Any, Any, Any, Any, float]:
        rot, noise = self.rot, self.noise
        z = self.rng.standard_normal(6 + DRAWS)
        accel, gyro = imu_reading(
            self.lin,
            self.prev_lin,
            self.ang,
            self.prev_ang,
            rot,
            1.0 / PHYSICS_HZ,
            G,
            self.lever,
            self.mount,
            z[:6],
            noise.accel_std,
            noise.gyro_std,
            noise.bias(z[6:]),
        )
        q_est = self.ahrs.update(gyro, accel, dt_s)
        hist = self.gyro_hist
        hist.append((t_ns, gyro[0], gyro[1], gyro[2]))
        del hist[:-5]
        if len(hist) == 5:  # evenly spaced samples: the least-squares slope's fixed weights
            h0, h1, _, h3, h4 = hist
            inv = 1e9 / (10.0 * (h4[0] - h0[0]) / 4.0)
            alpha = (
                (2.0 * (h4[1] - h0[1]) + h3[1] - h1[1]) * inv,
                (2.0 * (h4[2] - h0[2]) + h3[2] - h1[2]) * inv,
                (2.0 * (h4[3] - h0[3]) + h3[3] - h1[3]) * inv,
            )
        else:
            ts = [(h[0] - t_ns) / 1e9 for h in hist]
            a0, a1, a2 = stability.slopes_of(ts, [[h[1] for h in hist], [h[2] for h in hist], [h[3] for h in hist]])
            alpha = (a0, a1, a2)
        roll = math.atan2(rot[7], rot[8])
        pitch = -math.asin(max(-1.0, min(1.0, rot[6])))
        return q_est, gyro, accel, alpha, max(abs(roll), abs(pitch))

    def sonar(self, due: list[int]) -> list[float]:
        cast = np.flatnonzero(
            rays_that_may_hit(
                self.pos, self.rot, self.ray_from, self.ray_to, self.plane, self.world.obstacle_spheres, SPHERE_SLACK
            )
        ).tolist()
        best = [math.inf] * 5
        if cast:
            hits = pb.rayTestBatch(
                [self.froms[j] for j in cast],
                [self.tos[j] for j in cast],
                parentObjectUniqueId=self.body,
                parentLinkIndex=-1,
                physicsClientId=self.cid,
            )
            for j, h in zip(cast, hits, strict=True):
                if h[0] >= 0:
                    g = self.ray_group[j]
                    best[g] = min(best[g], h[2] * self.ray_len[j])
        return best

    def attitude(self) -> tuple[float, float, float]:
        return rpy_of_quat(*self.ahrs.q)  # the attitude filter's estimate

    def wheel_speeds(self) -> tuple[float, float]:
        return self.measured  # the encoders' last sample

    def sample_wheels(self, k: int) -> tuple[float, float]:
        ts_w = k * (1.0 / PHYSICS_HZ)
        if k:
            self.measured = (self.encoders[0].sample(ts_w), self.encoders[1].sample(ts_w))
        return self.measured

    def odom(self) -> tuple[Any, Any, Any, Any]:
        pos, orn, rot = self.pos, self.orn, self.rot
        return (
            (pos[0], pos[1], pos[2]),
            (orn[0], orn[1], orn[2], orn[3]),
            to_body(self.lin, rot),
            to_body(self.ang, rot),
        )

    def clearance(self) -> float:
        pos, out = self.pos, math.inf
        for ob, x, y, z, far2 in self.near:
            if (pos[0] - x) ** 2 + (pos[1] - y) ** 2 + (pos[2] - z) ** 2 > far2:
                continue  # getClosestPoints would find nothing
            pts = pb.getClosestPoints(self.body, ob, CONTACT_MARGIN, physicsClientId=self.cid)
            if pts:
                out = min(out, *(p[8] for p in pts))
        return out

    def progress(self) -> float:
        (x0, y0), pos = self.start_xy, self.pos
        return (pos[0] - x0) * math.cos(self.heading0) + (pos[1] - y0) * math.sin(self.heading0)

    def advance(self, cmd: tuple[float, float], dt_s: float) -> float:
        lin = self.lin
        self.veh.step(cmd[0], cmd[1], dt_s, self.pos, self.rot, lin, self.ang)
        belt_l, belt_r = self.veh.belts.tolist()
        self.encoders[0].advance(belt_l / self.r, dt_s)
        self.encoders[1].advance(belt_r / self.r, dt_s)
        pb.stepSimulation(physicsClientId=self.cid)
        return math.sqrt(lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2) * dt_s

    def lateral(self) -> float:
        pos, _ = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.cid)
        (x0, y0) = self.start_xy
        return -(pos[0] - x0) * math.sin(self.heading0) + (pos[1] - y0) * math.cos(self.heading0)


def _signed_slope(terrain: Terrain) -> float:
    base = getattr(terrain, "base", terrain)
    return signed_slope(getattr(base, "kind", "flat"), getattr(base, "slope_deg", 0.0))
