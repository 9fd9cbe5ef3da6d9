"""How a commanded pose is flown (``[flights] dynamics``): the seam between a pilot's
command and where the camera gets.

A :class:`Dynamics` takes the current pose and the pose a command asks for
(:func:`~datafactory.flights.motion.next_pose`) and returns a :class:`Move`: where the
camera got, and whether the way there crossed an obstacle's bounding box or touched the
mesh. :data:`DYNAMICS` (:data:`datafactory.config.registry.DYNAMICS`, the one registry)
maps the setting's name to a factory; a new model is one class plus one line there.

- ``kinematic`` (:class:`Kinematic`, the default and the paper's tables): the camera is
  at the commanded pose, and the move is the straight segment the
  :class:`~datafactory.flights.motion.Collider` tests.
- ``pybullet`` (:class:`PybulletDrone`): the scene mesh is a static concave triangle
  mesh in a pybullet world (``p.DIRECT``, one per flight, so a flight's physics depend on
  nothing flown before it in the process), the drone a sphere body of ``[flights]
  drone_radius_m`` with a Crazyflie's mass and thrust limit (:class:`Quadrotor`, after
  gym-pybullet-drones' CF2X model and its DSL PID gains). Each command becomes a
  reference trajectory (:func:`min_jerk`: the straight segment to the commanded point,
  timed by ``[flights] max_speed_mps`` and ``max_accel_mps2``; the yaw on the same clock;
  a turn in place is a yaw-only move), which a PID position controller with the
  reference's acceleration fed forward and a yaw controller track at 240 Hz. The thrust
  reaches the body through a first-order lag (:attr:`Quadrotor.thrust_tau_s`: the
  attitude loop and the rotors), so the body does lag its reference; the largest
  distance between the body and the reference segment, measured over moves of every
  direction and length (``tests/flights/test_dynamics.py``), is under
  :attr:`Quadrotor.tracking_bound_m`. The move ends when the reference has ended and the
  body has arrived (:attr:`Quadrotor.arrive_m`, ``arrive_mps``, ``arrive_deg``), on a
  timeout (the move ends where the body is) or when the body touches the scene (a
  pybullet contact point at distance <= 0: ``contact``). A path point within the body's
  radius of an obstacle's box is a ``bbox`` crossing. The camera rides on the body: its
  orientation is the body's attitude (thrust along body z, the yaw) times the start's
  mount (its pitch and roll).

**One collision rule.** :func:`sweep_radius_m` is the radius every pilot's move check and
the flight's :class:`~datafactory.flights.motion.Collider` sweep along a move: 0 under
``kinematic`` (the paper's point), the body's radius plus the tracking bound under
``pybullet``: a move whose swept sphere keeps clear is flown by a body that keeps clear.
:func:`flight_collider` builds that rule for a flight's start, for the flight and for
every pilot that checks its moves against the mesh; the pilots that read a depth image
(``forward``, a model's move check) sweep the same radius through the points it shows
(:func:`~datafactory.flights.motion.sweep_clear`).

Attitude is not integrated by pybullet: a quadrotor's attitude loop is an order of
magnitude faster than its position loop (gym-pybullet-drones' DSL controller), so the
body's z axis is taken to be the applied thrust's direction at each physics step, and
the attitude loop's delay is the thrust lag above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from datafactory.camera import Pose
from datafactory.config import registry
from datafactory.config.flights import FlightsSection
from datafactory.config.registry import Registry
from datafactory.flights.motion import Collider, heading_yaw, yaw_matrix
from datafactory.flights.scene import per_scene, scene_boxes
from datafactory.render.base import Renderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.stages.obstacles import grown_boxes
from datafactory.types import F64


@dataclass(frozen=True)
class Move:
    """One command flown.

    pose : where the camera is after the move (the commanded pose under ``kinematic``;
        where the body stopped under ``pybullet``: arrived, timed out, or at the contact).
    bbox, contact : the way there crossed an obstacle's box; touched the mesh.
    path_m : (K + 1, 3) float64 the positions flown through, the start first.
    arrived : within the tolerances of the commanded pose (always, under ``kinematic``).
    physics_steps : physics steps taken (0 under ``kinematic``).
    velocity_mps : (3,) float64 the body's world velocity at the move's end (zeros under
        ``kinematic``, whose camera does not move while it captures).
    yaw_rate_rps : the body's yaw rate at the move's end (radians per second, + = left).
    """

    pose: Pose
    bbox: bool
    contact: bool
    path_m: F64
    arrived: bool
    physics_steps: int
    velocity_mps: F64 = field(default_factory=lambda: np.zeros(3))
    yaw_rate_rps: float = 0.0


class Dynamics(Protocol):
    """How a flight's commands are flown; one object per flight.

    ``body_radius_m`` is known before the start is drawn (the start keeps that far from
    every surface); :meth:`start` is called once with the start pose and the flight's
    collision test, then :meth:`move` per command, and :meth:`close` at the end.
    """

    body_radius_m: float

    def start(self, pose: Pose, collider: Collider) -> None: ...

    def move(self, pose: Pose, commanded: Pose) -> Move: ...

    def close(self) -> None: ...


class Kinematic:
    """The camera jumps to the commanded pose; the move is the straight segment."""

    body_radius_m = 0.0

    @staticmethod
    def sweep_m(fc: FlightsSection) -> float:
        return 0.0

    def __init__(self, renderer: Renderer, fc: FlightsSection) -> None:
        self.collider: Collider | None = None

    def start(self, pose: Pose, collider: Collider) -> None:
        self.collider = collider

    def move(self, pose: Pose, commanded: Pose) -> Move:
        assert self.collider is not None, "move before start"
        bbox, contact = self.collider.check(pose.t, commanded.t)
        return Move(commanded, bbox, contact, np.stack([pose.t, commanded.t]), True, 0)

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class Quadrotor:
    """The pybullet drone: a small quadrotor (gym-pybullet-drones' Crazyflie 2.x, CF2X)
    and its controller. SI units; gains act on the position error in newtons.

    The position gains are the DSL PID controller's: per unit mass they are 14.8 s^-2 and
    7.4 s^-1 horizontally (natural frequency 3.8 rad/s, damping 0.96) and 46 s^-2 and
    18.5 s^-1 vertically (6.8 rad/s, 1.36). They act on the error to the reference
    trajectory, whose acceleration is fed forward, so they only correct what the thrust
    lag and the limits leave.
    """

    mass_kg: float = 0.027
    thrust_to_weight: float = 2.25
    """Maximum total thrust over weight; the vertical component is served first."""
    gravity_mps2: float = 9.8
    rate_hz: int = 240
    """Physics (and controller) rate."""
    kp_n_per_m: tuple[float, float, float] = (0.4, 0.4, 1.25)
    ki_n_per_ms: tuple[float, float, float] = (0.05, 0.05, 0.05)
    kd_ns_per_m: tuple[float, float, float] = (0.2, 0.2, 0.5)
    integral_limit_ms: tuple[float, float, float] = (2.0, 2.0, 0.15)
    """The integral of the position error is clipped to this (metre-seconds), per axis."""
    thrust_tau_s: float = 0.04
    """Time constant of the first-order lag between the commanded and the applied thrust
    (the attitude loop and the rotors' spin-up: a Crazyflie's attitude loop settles in
    tens of milliseconds)."""
    yaw_gain_per_s: float = 4.0
    """Yaw rate commanded per radian of yaw error, on top of the reference's yaw rate."""
    max_yaw_rate_dps: float = 180.0
    """The reference's peak yaw rate, and the limit of the commanded one."""
    arrive_m: float = 0.02
    arrive_mps: float = 0.05
    arrive_deg: float = 1.0
    """A move has arrived when its reference has ended and the body is within
    ``arrive_m`` of the commanded point, slower than ``arrive_mps`` and within
    ``arrive_deg`` of the commanded yaw."""
    settle_s: float = 2.0
    """A move that has not arrived this long after its reference ended ends where the
    body is."""
    tracking_bound_m: float = 0.05
    """The largest distance between the body and its move's reference segment, during the
    move and at its end, for moves within ``[flights] max_speed_mps`` and
    ``max_accel_mps2`` up to 3 m/s and 5 m/s^2 (measured over moves in every direction:
    the tests; what the collision rule adds to the body's radius)."""

    @property
    def max_thrust_n(self) -> float:
        return self.thrust_to_weight * self.mass_kg * self.gravity_mps2


CRAZYFLIE = Quadrotor()


def body_rotation(thrust_dir: F64, yaw_rad: float) -> F64:
    """(3, 3) float64 R_world_body of a quadrotor whose body z is ``thrust_dir`` (unit) and
    whose heading is ``yaw_rad`` (body x projected on the horizontal plane, as near as the
    tilt allows); ``yaw_matrix(yaw_rad)`` when the thrust is vertical."""
    z = np.asarray(thrust_dir, np.float64)
    xc = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    y = np.cross(z, xc)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=1)


def limit_thrust(force_n: Sequence[float], max_n: float) -> list[float]:
    """(3,) the commanded force (newtons) within a quadrotor's reach: its vertical part in
    [0, max_n] (rotors only push), its horizontal part scaled to what is left of max_n."""
    fz = min(max(float(force_n[2]), 0.0), max_n)
    h = math.hypot(float(force_n[0]), float(force_n[1]))
    h_max = math.sqrt(max(max_n * max_n - fz * fz, 0.0))
    s = h_max / h if h > h_max else 1.0
    return [float(force_n[0]) * s, float(force_n[1]) * s, fz]


def sweep_radius_m(fc: FlightsSection) -> float:
    """The radius of the sphere that every pilot's move check and the flight's collision
    rule sweep along a move under ``fc.dynamics``: 0 for the paper's point camera
    (``kinematic``), the body's radius plus :attr:`Quadrotor.tracking_bound_m` for the
    pybullet drone."""
    return DYNAMICS[fc.dynamics].sweep_m(fc)


def flight_collider(renderer: Renderer, fc: FlightsSection, start: F64) -> Collider:
    """The collision rule of a flight from ``start`` (3,): the scene's object boxes less
    the start's enclosures, ``[flights] collision`` and ``collision_margin_m``, and the
    swept radius of ``fc.dynamics`` (:func:`sweep_radius_m`). The flight and every pilot
    that checks its moves against the mesh build it here."""
    return Collider.for_start(
        renderer,
        scene_boxes(renderer.scene),
        np.asarray(start, np.float64),
        fc.collision,
        fc.collision_margin_m,
        sweep_radius_m(fc),
    )


def min_jerk(t_s: float, duration_s: float) -> tuple[float, float, float]:
    """The minimum-jerk profile (Flash and Hogan 1985) at ``t_s``: (s, ds/dt, d2s/dt2) of
    ``s = 10 u^3 - 15 u^4 + 6 u^5``, ``u = t / duration`` clipped to [0, 1]: from rest at 0
    to rest at 1. Its peak rate is ``1.875 / duration`` (at the middle), its peak
    acceleration ``5.7735 / duration^2`` (at ``u = 0.2113``)."""
    if duration_s <= 0 or t_s >= duration_s:
        return 1.0, 0.0, 0.0
    u = max(t_s, 0.0) / duration_s
    s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
    ds = 30.0 * u * u * (1.0 - u) * (1.0 - u) / duration_s
    d2s = 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / (duration_s * duration_s)
    return s, ds, d2s


MIN_JERK_PEAK_RATE = 1.875
MIN_JERK_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


def move_duration_s(
    length_m: float, yaw_rad: float, max_speed_mps: float, max_accel_mps2: float, max_yaw_rps: float
) -> float:
    """How long the minimum-jerk reference of a move of ``length_m`` and ``yaw_rad`` lasts:
    the shortest time in which neither its peak speed, its peak acceleration nor its
    peak yaw rate exceeds the limit (position and yaw share the clock)."""
    t_speed = MIN_JERK_PEAK_RATE * length_m / max_speed_mps
    t_accel = math.sqrt(MIN_JERK_PEAK_ACCEL * length_m / max_accel_mps2)
    t_yaw = MIN_JERK_PEAK_RATE * abs(yaw_rad) / max_yaw_rps
    return max(t_speed, t_accel, t_yaw)


class PybulletDrone:
    """A sphere body flown through the scene along a reference trajectory (the module doc)."""

    def __init__(
        self, renderer: Renderer, fc: FlightsSection, model: Quadrotor = CRAZYFLIE
    ) -> None:
        self.renderer, self.model = renderer, model
        self.body_radius_m = fc.drone_radius_m
        self.max_speed_mps, self.max_accel_mps2 = fc.max_speed_mps, fc.max_accel_mps2
        self.client: int | None = None
        self.boxes = np.zeros((0, 2, 3))

    @staticmethod
    def sweep_m(fc: FlightsSection) -> float:
        return fc.drone_radius_m + CRAZYFLIE.tracking_bound_m

    def start(self, pose: Pose, collider: Collider) -> None:
        import pybullet as p  # imported here: only this model needs it

        assert self.client is None, "a PybulletDrone flies one flight"
        self.p = p
        # a path point within the body's radius of a box: the body overlaps the box
        self.boxes = grown_boxes(collider.boxes, self.body_radius_m)
        c = self.client = p.connect(p.DIRECT)
        m = self.model
        p.setGravity(0.0, 0.0, -m.gravity_mps2, physicsClientId=c)
        p.setTimeStep(1.0 / m.rate_hz, physicsClientId=c)
        vertices, indices = _mesh_lists(self.renderer.scene)
        shape = p.createCollisionShape(
            p.GEOM_MESH,
            vertices=vertices,
            indices=indices,
            flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
            physicsClientId=c,
        )
        self.scene_body = p.createMultiBody(0.0, shape, physicsClientId=c)
        sphere = p.createCollisionShape(p.GEOM_SPHERE, radius=self.body_radius_m, physicsClientId=c)
        self.body = p.createMultiBody(
            m.mass_kg, sphere, basePosition=pose.t.tolist(), physicsClientId=c
        )
        # no air drag (pybullet damps every body by default); no spin from grazing contacts
        p.changeDynamics(
            self.body,
            -1,
            linearDamping=0.0,
            angularDamping=0.0,
            lateralFriction=0.0,
            physicsClientId=c,
        )
        fwd = heading_yaw(pose.R[:, 2])
        self.yaw = 0.0 if fwd is None else fwd
        # the camera's mount on a level body heading `yaw` (the start's pitch and roll)
        self.mount = yaw_matrix(-self.yaw) @ pose.R
        self.thrust_dir = np.array([0.0, 0.0, 1.0])
        self.force = [0.0, 0.0, m.mass_kg * m.gravity_mps2]  # hovering
        self.integral = [0.0, 0.0, 0.0]

    def camera_pose(self, position: F64) -> Pose:
        T = np.eye(4)
        T[:3, :3] = body_rotation(self.thrust_dir, self.yaw) @ self.mount
        T[:3, 3] = position
        return Pose(T)

    def move(self, pose: Pose, commanded: Pose) -> Move:
        assert self.client is not None, "move before start"
        p, c, m = self.p, self.client, self.model
        fa, fb = heading_yaw(pose.R[:, 2]), heading_yaw(commanded.R[:, 2])
        delta = 0.0 if fa is None or fb is None else math.remainder(fb - fa, 2 * math.pi)
        yaw0 = self.yaw
        dt = 1.0 / m.rate_hz
        # plain floats: a physics step is a few pybullet calls, and numpy's per-call cost on
        # 3-vectors would be most of it
        kp, ki, kd = m.kp_n_per_m, m.ki_n_per_ms, m.kd_ns_per_m
        ilim = m.integral_limit_ms
        mass, weight_n = m.mass_kg, m.mass_kg * m.gravity_mps2
        max_rate = math.radians(m.max_yaw_rate_dps)
        arrive_yaw = math.radians(m.arrive_deg)
        lag = min(dt / m.thrust_tau_s, 1.0)
        body, scene = self.body, self.scene_body
        pos = p.getBasePositionAndOrientation(body, physicsClientId=c)[0]
        vel = p.getBaseVelocity(body, physicsClientId=c)[0]
        # the reference starts where the body is and ends at the commanded point
        start = list(pos)
        goal = [float(x) for x in commanded.t]
        span = [goal[k] - start[k] for k in range(3)]
        length = math.sqrt(span[0] ** 2 + span[1] ** 2 + span[2] ** 2)
        duration = move_duration_s(length, delta, self.max_speed_mps, self.max_accel_mps2, max_rate)
        n_max = int(math.ceil((duration + m.settle_s) * m.rate_hz))
        ix, iy, iz = self.integral
        fx, fy, fz = self.force
        sx, sy, sz = span
        ox, oy, oz = start
        kpx, kpy, kpz = kp
        kix, kiy, kiz = ki
        kdx, kdy, kdz = kd
        lx, ly, lz = ilim
        f_max = m.max_thrust_n
        gain, yaw_goal = m.yaw_gain_per_s, yaw0 + delta
        # the reference, once: (s, ds/dt, d2s/dt2) at each physics step's start
        ref = [min_jerk(k * dt, duration) for k in range(int(math.ceil(duration / dt)) + 1)]
        rest = (1.0, 0.0, 0.0)  # after the reference: hold the commanded point
        path = [pos]
        contact = arrived = False
        yaw_rate = 0.0
        n = 0
        for n in range(1, n_max + 1):  # noqa: B007 - n is the count
            sr, dsr, d2sr = ref[n - 1] if n <= len(ref) else rest
            px, py, pz = pos
            vx, vy, vz = vel
            ex, ey, ez = ox + sr * sx - px, oy + sr * sy - py, oz + sr * sz - pz
            ix = min(max(ix + ex * dt, -lx), lx)
            iy = min(max(iy + ey * dt, -ly), ly)
            iz = min(max(iz + ez * dt, -lz), lz)
            want = (
                mass * d2sr * sx + kpx * ex + kix * ix + kdx * (dsr * sx - vx),
                mass * d2sr * sy + kpy * ey + kiy * iy + kdy * (dsr * sy - vy),
                mass * d2sr * sz + kpz * ez + kiz * iz + kdz * (dsr * sz - vz) + weight_n,
            )
            cx, cy, cz = limit_thrust(want, f_max)
            fx += lag * (cx - fx)
            fy += lag * (cy - fy)
            fz += lag * (cz - fz)
            yaw_rate = dsr * delta + gain * (yaw0 + sr * delta - self.yaw)
            yaw_rate = max(-max_rate, min(max_rate, yaw_rate))
            self.yaw += yaw_rate * dt
            p.applyExternalForce(body, -1, (fx, fy, fz), pos, p.WORLD_FRAME, physicsClientId=c)
            p.stepSimulation(physicsClientId=c)
            pos = p.getBasePositionAndOrientation(body, physicsClientId=c)[0]
            vel = p.getBaseVelocity(body, physicsClientId=c)[0]
            path.append(pos)
            if any(cp[8] <= 0.0 for cp in p.getContactPoints(body, scene, physicsClientId=c)):
                contact = True
                break
            if (
                n * dt >= duration
                and math.dist(goal, pos) < m.arrive_m
                and math.hypot(*vel) < m.arrive_mps
                and abs(yaw_goal - self.yaw) < arrive_yaw
            ):
                arrived = True
                break
        integral, force = [ix, iy, iz], [fx, fy, fz]
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm > 1e-9:  # the body's z axis: the applied thrust's direction
            self.thrust_dir = np.array(force) / norm
        self.integral, self.force = integral, force
        P = np.asarray(path, np.float64)
        bbox = bool(_points_in_boxes(P, self.boxes))
        return Move(
            self.camera_pose(P[-1]),
            bbox,
            contact,
            P,
            arrived,
            n,
            np.asarray(vel, np.float64),
            float(yaw_rate),
        )

    def close(self) -> None:
        if self.client is not None:
            self.p.disconnect(physicsClientId=self.client)
            self.client = None

    def __del__(self) -> None:  # a flight that raised still frees its pybullet world
        try:
            self.close()
        except Exception:  # noqa: BLE001, S110 - at interpreter exit pybullet may be gone
            pass


def _mesh_lists(scene: SceneMesh) -> tuple[list[list[float]], list[int]]:
    """The scene's vertices and face indices as the Python lists pybullet's
    ``createCollisionShape`` reads, once per scene and process: pybullet keeps a reference
    to every vertex list it is given and never frees it, so lists made per flight would
    leak a mesh's worth of objects each flight (lists shared by the flights of a scene
    leak once)."""
    return per_scene(
        scene,
        ("pybullet-lists",),
        lambda: (
            np.asarray(scene.vertices, np.float64).tolist(),
            np.asarray(scene.faces, np.int64).ravel().tolist(),
        ),
    )


def _points_in_boxes(points: F64, boxes: F64) -> bool:
    """Whether any of ``points`` (K, 3) lies in any closed box (B, 2, 3)."""
    if not len(boxes):
        return False
    inside = (boxes[None, :, 0] <= points[:, None]) & (points[:, None] <= boxes[None, :, 1])
    return bool(inside.all(axis=2).any())


class DynamicsModel(Protocol):
    """A ``[flights] dynamics`` entry: builds a flight's :class:`Dynamics` and says the
    radius its collision rule sweeps (before any flight starts)."""

    def __call__(self, renderer: Renderer, fc: FlightsSection) -> Dynamics: ...

    def sweep_m(self, fc: FlightsSection) -> float: ...


DYNAMICS: Registry[DynamicsModel] = registry.DYNAMICS
"""``[flights] dynamics`` -> its model (``model(renderer, fc) -> Dynamics``, ``model.sweep_m(fc)``)."""


def make_dynamics(renderer: Renderer, fc: FlightsSection) -> Dynamics:
    """The :class:`Dynamics` of one flight under ``fc.dynamics``."""
    return DYNAMICS[fc.dynamics](renderer, fc)
