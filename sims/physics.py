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

import numpy as np

from ingest.simrun import SimRecord
from sims._bullet import pb
from sims.contact import BELT, PHASE, RESISTANCE, TRACK_COLUMNS, RutMap, contact_params, contact_points, soil_step
from sims.geometry import Box, Circle, quat_from_matrix
from sims.record import PHYSICS_HZ, SIM_EPOCH_NS, Episode, Recorder, cone_angles, every, sonar_reading
from sims.scenario import Scenario
from sims.sensors import AttitudeFilter, Encoder, imu_reading, rays_that_may_hit, to_body
from sims.soil import SoilLaw
from sims.terrain import PlaneTerrain, RoughTerrain, SpectralTerrain, Terrain, frame_at, ground_at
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
SPHERE_SLACK = 0.2  # m: more than Bullet's collision margins add to a shape (clearance queries, rays)
STALL_BACK_M = 2.0  # sliding back this far along the course ends the run as a stall
SETTLE_S = 2.0  # s: on rough ground the parked vehicle comes to rest on the soil before a run starts


def quat_to_matrix(q: tuple[float, float, float, float]) -> tuple[float, ...]:
    """Row-major world-from-body rotation of a quaternion (x, y, z, w)."""
    return pb.getMatrixFromQuaternion(q)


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
        law = SoilLaw.of(config)
        # arc nodes (x, z above the track bottom, area), front and rear: radius half the track height
        rad = 0.5 * v.track_height_m
        arc_len = rad * math.radians(30.0)
        self.arcs = np.array(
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
        # The sprocket's polygon (chordal) effect: a belt on z teeth leaves the sprocket at
        # omega R cos(theta), theta sweeping [-pi/z, pi/z] once a pitch p = 2 R sin(pi/z); R is
        # the pitch radius whose mean belt speed is omega r. The two belts start at seeded phases.
        radius = config.drive_wheel_radius_m
        teeth = v.sprocket_teeth
        tooth = math.pi / teeth if teeth else 0.0  # half the angle of one tooth
        chord_mean = math.sin(tooth) / tooth if teeth else 1.0
        dt = 1.0 / PHYSICS_HZ
        gx, gy = terrain.grad if isinstance(terrain, PlaneTerrain) else (0.0, 0.0)
        self.params = contact_params(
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
        )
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


def _reach(ob: Box | Circle) -> float:
    """Radius of a sphere about the obstacle's centre that holds its shape (a rock's hull lies
    inside its box)."""
    if isinstance(ob, Circle):
        return math.hypot(ob.r, 0.5 * ob.height)
    return math.sqrt(ob.hx * ob.hx + ob.hy * ob.hy + 0.25 * ob.height * ob.height)


def _quat(rot: np.ndarray) -> tuple[float, float, float, float]:
    from sims.geometry import quat_from_matrix  # noqa: PLC0415

    return quat_from_matrix(rot)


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
    ray_from, ray_to = np.array(froms), np.array(tos)
    # Rays that provably hit nothing are not cast (sims.sensors.rays_that_may_hit): on a plane
    # the ground is known exactly; obstacles by their bounding spheres.
    plane = world.terrain.grad if isinstance(world.terrain, PlaneTerrain) else (math.nan, math.nan)
    # the steps where some group is due, over one period of all their rates
    period = math.lcm(*every_sonar)
    sonar_due = [any(j % e == 0 for e in every_sonar) for j in range(period)]

    speed0 = scenario.initial_speed_mps
    pos0, orn0 = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    rot0 = quat_to_matrix(orn0)
    v_init = (rot0[0] * speed0, rot0[3] * speed0, rot0[6] * speed0)
    pb.resetBaseVelocity(body, v_init, (0, 0, 0), physicsClientId=cid)
    veh.set_belts(speed0)
    cmd = (speed0 / r, speed0 / r)
    heading0 = math.atan2(rot0[3], rot0[0])
    r_wb = np.array(rot0).reshape(3, 3)
    mount = Mounting.of(imu.roll_deg, imu.pitch_deg, imu.yaw_deg).m
    q_sensor = quat_from_matrix(r_wb @ np.array(mount).reshape(3, 3).T)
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
    noise = (imu.accel_noise_std, imu.accel_bias, imu.gyro_noise_std, imu.gyro_bias)
    dse = stability.dse_sampler(cfg.stability, cfg.vehicle)
    start_xy = pos0[:2]
    # Beyond these squared distances between centres an obstacle has nothing within the margin.
    clearance_from = [
        (ob, x, y, z, (reach + world.vehicle_reach + CONTACT_MARGIN + SPHERE_SLACK) ** 2)
        for ob, (x, y, z, reach) in zip(world.obstacles, world.obstacle_spheres.tolist(), strict=True)
    ]
    k = 0
    for k in range(int(scenario.timeout_s * PHYSICS_HZ) + 1):
        t_ns = SIM_EPOCH_NS + k * dt_ns
        pos, orn = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        lin, ang = pb.getBaseVelocity(body, physicsClientId=cid)
        rot = quat_to_matrix(orn)

        if k % every_imu == 0:
            last_accel, last_gyro = imu_reading(
                lin, prev_lin, ang, prev_ang, rot, dt, G, lever, mount, rng.standard_normal(6), *noise
            )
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
            last_dse = dse(last_accel, alpha, slope_signed)
            dse_max = max(dse_max, last_dse)
            roll = math.atan2(rot[7], rot[8])
            pitch = -math.asin(max(-1.0, min(1.0, rot[6])))
            tilt_max = max(tilt_max, abs(roll), abs(pitch))
        prev_lin, prev_ang = lin, ang

        if sonar_due[k % period]:
            cast = np.flatnonzero(
                rays_that_may_hit(pos, rot, ray_from, ray_to, plane, world.obstacle_spheres, SPHERE_SLACK)
            ).tolist()
            best = [math.inf] * 5
            if cast:
                hits = pb.rayTestBatch(
                    [froms[j] for j in cast],
                    [tos[j] for j in cast],
                    parentObjectUniqueId=body,
                    parentLinkIndex=-1,
                    physicsClientId=cid,
                )
                for j, h in zip(cast, hits, strict=True):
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
            rec.odom(
                t_ns, (pos[0], pos[1], pos[2]), (orn[0], orn[1], orn[2], orn[3]), to_body(lin, rot), to_body(ang, rot)
            )
            for ob, x, y, z, far2 in clearance_from:
                if (pos[0] - x) ** 2 + (pos[1] - y) ** 2 + (pos[2] - z) ** 2 > far2:
                    continue  # getClosestPoints would find nothing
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
        belt_l, belt_r = veh.belts.tolist()
        encoders[0].advance(belt_l / r, dt)
        encoders[1].advance(belt_r / r, dt)
        pb.stepSimulation(physicsClientId=cid)
        path += math.sqrt(lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2) * dt

    pos, _ = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
    lateral = -(pos[0] - start_xy[0]) * math.sin(heading0) + (pos[1] - start_xy[1]) * math.cos(heading0)
    ep = Episode(ended, min_clear, dse_max, math.degrees(tilt_max), k * dt, path, lateral)
    return rec.finish(scenario, cfg, slope_signed, ep, ROLLOVER_DEG)


def _signed_slope(terrain: Terrain) -> float:
    base = getattr(terrain, "base", terrain)
    return signed_slope(getattr(base, "kind", "flat"), getattr(base, "slope_deg", 0.0))
