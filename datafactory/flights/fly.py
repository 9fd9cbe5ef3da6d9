"""One test flight (:func:`fly_one`), the task an executor maps (:func:`flight_task`).

A flight is a pure function of (manifest, mode, policy, flight index): its start pose,
its target and every draw of its policy come from
``rng_for(run seed, Stage.FLIGHTS, flight index, slot)``, so it is the same whichever
worker flies it. The start and target do not depend on the policy: every policy flies
from the same starts toward the same targets (and both modes from the same positions).

The world of a flight is :class:`FlightSim` (the protocol is in its docstring); a pilot
commands each step, and a blocked pilot's command goes through :func:`blocked_rule`
(``[flights] blocked``). Every flight records why it ended (:data:`END_REASONS`).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datafactory.camera import Pose
from datafactory.config import derive
from datafactory.config.flights import FlightsSection
from datafactory.flights.dynamics import flight_collider, make_dynamics
from datafactory.flights.motion import Command, next_pose, turn_toward_deeper_half
from datafactory.flights.painted import surface_probes
from datafactory.flights.policies import SHIPPING, FlightParts, Observation, make_policy, model_spec
from datafactory.flights.scene import per_scene, scene_voxels
from datafactory.flights.starts import start_pose, target_point
from datafactory.io.atomic import write_npz
from datafactory.manifest import Manifest
from datafactory.pipeline import RunPlan, renderer_for
from datafactory.render.sensor import observe
from datafactory.seeding import Stage, rng_for
from datafactory.types import F64

PROBE_SLOT = 2
"""``sample_id`` of a scene's paint probes (drawn per scene id, so no flight index ever uses
slot 2); slots 0 and 1 are the start and target (:mod:`datafactory.flights.starts`)."""
POLICY_SLOT0 = 3
"""A policy's generator: slot ``3 + crc32(name)``."""
SENSOR_SLOT0 = 2**33
"""The sensor noise of a flight's capture k (the start is 0): slot ``2**33 + k``, above
every policy's slot (``3 + crc32`` < 2**32 + 3)."""

FLIGHT_FORMAT = 2
"""2: ``blocked`` per command and the end reasons ``bbox``, ``contact`` and ``blocked``
(format 1 said ``collision``)."""

END_REASONS: tuple[str, ...] = ("max_steps", "stall", "bbox", "contact", "blocked")
"""Why a flight ends: the step cap; the stall rule; a move that crosses an obstacle's
bounding box; a move through the mesh; still blocked after turning a full circle."""
COLLISION_ENDS = ("bbox", "contact")


def policy_slot(name: str) -> int:
    return POLICY_SLOT0 + zlib.crc32(name.encode())


@dataclass(frozen=True)
class Flight:
    """One flight. S = moves made, C = commands given (S, or S + 1 when the last collided).

    poses : (S + 1, 4, 4) float64 T_world_cam, the start first.
    goto, lookat : (C, 2) float32 pixels commanded, NaN where the command had none.
    yaw_rad : (C,) float64 yaw turned (radians, + = left).
    blocked : (C,) bool, the pilot was blocked (no valid move) at that command.
    new_voxels, new_surface, new_painted : (S + 1,) int64 per pose, the start first.
    policy_s, sim_s : (C,) float64 seconds: the pilot; the move, collision test, capture
        and map updates that followed. sim0_s: the start's capture and map update.
    target : (3,) float64 metres. surface_seen : flat ids of the surface voxels seen.
    summary : the per-flight metrics (JSON-able), ``end`` one of :data:`END_REASONS`.
    """

    poses: F64
    goto: np.ndarray
    lookat: np.ndarray
    yaw_rad: F64
    blocked: np.ndarray
    new_voxels: np.ndarray
    new_surface: np.ndarray
    new_painted: np.ndarray
    policy_s: F64
    sim_s: F64
    sim0_s: float
    target: F64
    surface_seen: np.ndarray
    grid_origin: F64
    grid_shape: np.ndarray
    voxel_m: float
    summary: dict

    def arrays(self, key: str) -> dict[str, np.ndarray]:
        """What the flight's ``.npz`` holds (``key``: its completion key)."""
        return {
            "format": np.array(FLIGHT_FORMAT),
            "key": np.array(key),
            "summary": np.array(json.dumps(self.summary, sort_keys=True)),
            "end": np.array(self.summary["end"]),
            "poses": self.poses,
            "goto": self.goto,
            "lookat": self.lookat,
            "yaw_rad": self.yaw_rad,
            "blocked": self.blocked,
            "new_voxels": self.new_voxels,
            "new_surface": self.new_surface,
            "new_painted": self.new_painted,
            "policy_s": self.policy_s,
            "sim_s": self.sim_s,
            "sim0_s": np.array(self.sim0_s),
            "target": self.target,
            "surface_seen": self.surface_seen,
            "grid_origin": self.grid_origin,
            "grid_shape": self.grid_shape,
            "voxel_m": np.array(self.voxel_m),
        }


def _nan2() -> np.ndarray:
    return np.full(2, np.nan, np.float32)


def blocked_rule(
    cmd: Command, obs: Observation, fc: FlightsSection, turning: float | None = None
) -> Command:
    """What is flown for ``cmd``: under ``[flights] blocked = "turn"`` a blocked pilot turns
    in place (:func:`~datafactory.flights.motion.turn_toward_deeper_half`, on the depth the
    pilot read: ``cmd.depth_m``, else the observation's); otherwise the
    command as given (a blocked pilot's fallback pixels). ``turning``: the yaw of the
    previous step when it was such a turn (:attr:`FlightSim.turning`); a pilot still
    blocked turns the same way again, so that its turns look all around instead of
    swinging back and forth between two headings."""
    if cmd.blocked and fc.blocked == "turn":
        depth = obs.depth_m if cmd.depth_m is None else cmd.depth_m
        turn = turn_toward_deeper_half(depth, obs.intr, fc.blocked_turn_deg)
        if turning is not None and (turning > 0) != (turn.yaw_rad > 0):
            return Command(None, None, -turn.yaw_rad, blocked=True)
        return turn
    return cmd


@dataclass(frozen=True)
class StepResult:
    """What one :meth:`FlightSim.step` did.

    obs : the capture at the new pose (the old one when the move collided).
    new_voxels, new_surface, new_painted : what the new capture saw first (0 on a collision).
    end : why the flight ended at this step (:data:`END_REASONS`), or None.
    bbox, contact : the move crossed an obstacle's box, touched the mesh.
    commanded : the pose the command asked for (reached unless the move collided).
    """

    obs: Observation
    new_voxels: int
    new_surface: int
    new_painted: int
    end: str | None
    bbox: bool
    contact: bool
    commanded: Pose


class FlightSim:
    """The world of one flight: its scene, start, target, voxel map, collision test and
    paint probes; :meth:`step` applies one command. ``fly`` and the Gymnasium environment
    both step this, so their trajectories are the same bytes.

    The protocol (the paper's "Experimental settings"): the start is captured; each
    command asks for a pose (:func:`~datafactory.flights.motion.next_pose`) that the
    flight's dynamics (``[flights] dynamics``, :mod:`datafactory.flights.dynamics`) fly to;
    a move that collides ends the flight where it was (the pose is not reached); otherwise
    the pose reached is captured and its rays update the voxel map. The flight also ends
    after ``max_steps`` moves, when fewer than ``stall_voxels`` new voxels were seen at each
    of the last ``stall_steps`` poses, or when a pilot is still blocked after turning a full
    circle. Each step is recorded; :meth:`flight` is the record, :meth:`close` frees the
    dynamics (a pybullet world). ``parts``: the voxel map's and the paint metric's
    implementations (:class:`~datafactory.flights.policies.FlightParts`).
    """

    def __init__(self, plan: RunPlan, mode: str, index: int, parts: FlightParts = SHIPPING) -> None:
        man = plan.manifest
        self.man, self.fc, self.mode, self.index = man, man.flights, mode, index
        self.intr = plan.intrinsics
        self.scene_id = plan.scene_for_shard(index)
        self.renderer = renderer_for(plan, self.scene_id)
        self.level = mode == "2d"
        self.dynamics = make_dynamics(self.renderer, self.fc)
        # a body's start keeps its radius from every surface (the pose sampler's check)
        poses = man.poses.with_body(self.dynamics.body_radius_m)
        starts = man if poses is man.poses else derive(man, poses=poses)
        self.pose = start_pose(self.renderer, starts, mode, index)
        self.target = target_point(self.renderer, man, mode, self.pose.t, index)
        self.vox = scene_voxels(self.renderer.scene, self.fc.voxel_m)
        self.vmap = parts.voxel_map(self.vox, self.fc.ray_stride)
        self.collider = flight_collider(self.renderer, self.fc, self.pose.t)
        self.dynamics.start(self.pose, self.collider)
        self.painter = None
        if self.fc.painted_samples:
            fc, scene_id, renderer = self.fc, self.scene_id, self.renderer
            probes = per_scene(
                renderer.scene,
                ("probes", fc.painted_samples, man.run.seed, scene_id),
                lambda: surface_probes(
                    renderer,
                    fc.painted_samples,
                    rng_for(man.run.seed, Stage.FLIGHTS, scene_id, PROBE_SLOT),
                ),
            )
            self.painter = parts.painted(renderer, probes, man.labels, self.intr)
        self.steps = 0
        self.stall = 0
        self.turns_blocked = 0
        self.turning: float | None = None
        """The yaw of the last step when it was a blocked turn in place, else None."""
        self.end: str | None = None
        self.bbox_crossings = 0
        self.contacts = 0
        # a blocked pilot that has turned this often in a row has looked all around
        self.max_blocked_turns = math.ceil(360.0 / self.fc.blocked_turn_deg - 1e-9)
        self.obs: Observation | None = None
        # the record (:class:`Flight`): per pose, the start first; per command
        self.poses: list[F64] = [self.pose.T_world_cam]
        self.new_v: list[int] = []
        self.new_s: list[int] = []
        self.new_p: list[int] = []
        self.gotos: list[np.ndarray] = []
        self.lookats: list[np.ndarray] = []
        self.yaws: list[float] = []
        self.blocked: list[bool] = []
        self.policy_s: list[float] = []
        self.sim_s: list[float] = []
        self.sim0_s = 0.0
        self.physics_steps = 0
        self.velocity_mps = np.zeros(3)
        """The body's world velocity (m/s) when the current capture was taken (zeros under
        ``kinematic``); ``yaw_rate_rps`` its yaw rate: what a capture's motion blur reads."""
        self.yaw_rate_rps = 0.0

    def _capture(self) -> tuple[Observation, int, int, int]:
        """Render the current pose: the voxel map and the paint probes measure what the view
        covers from the exact depth (the flight's metrics); the pilot's observation is what
        the sensor reads (``[camera.noise]``, :func:`~datafactory.render.sensor.observe`,
        blurred by the body's motion during the exposure), from capture ``steps``'s own
        generator ``rng_for(seed, FLIGHTS, index, SENSOR_SLOT0 + steps)``."""
        frame = self.renderer.render(self.intr, self.pose)
        nv, ns = self.vmap.integrate(frame.depth_m, self.intr, self.pose)
        npaint = self.painter.add(frame.depth_m, self.pose) if self.painter is not None else 0
        rgb, depth = frame.rgb, frame.depth_m
        noise = self.man.camera.noise
        if noise.on:
            rng = rng_for(self.man.run.seed, Stage.FLIGHTS, self.index, SENSOR_SLOT0 + self.steps)
            rgb, depth = observe(
                rgb,
                depth,
                self.intr,
                self.pose.R,
                noise,
                rng,
                self.velocity_mps,
                self.yaw_rate_rps,
            )
        obs = Observation(rgb, depth, self.pose.T_world_cam, self.intr, self.steps)
        return obs, nv, ns, npaint

    def reset(self) -> tuple[Observation, int, int, int]:
        """Capture the start: (observation, new voxels, new surface voxels, new painted)."""
        assert self.obs is None, "a FlightSim is reset once"
        t0 = time.perf_counter()
        obs, nv, ns, npaint = self._capture()
        self.sim0_s = time.perf_counter() - t0
        self.obs = obs
        self.new_v.append(nv)
        self.new_s.append(ns)
        self.new_p.append(npaint)
        return obs, nv, ns, npaint

    def step(self, cmd: Command, policy_s: float = 0.0) -> StepResult:
        """Fly ``cmd`` (as :func:`blocked_rule` resolved it) from the current pose;
        ``policy_s`` : the seconds the pilot took to give it (recorded)."""
        assert self.obs is not None and self.end is None, "step after reset, before the end"
        t0 = time.perf_counter()
        before = self.pose
        nxt = next_pose(
            self.pose, cmd, self.intr, self.fc.step_m, self.man.camera.fov_deg, self.level
        )
        self.gotos.append(cmd.goto_px if cmd.goto_px is not None else _nan2())
        self.lookats.append(cmd.lookat_px if cmd.lookat_px is not None else _nan2())
        self.blocked.append(cmd.blocked)
        self.yaws.append(_yaw_between(before, nxt))
        self.policy_s.append(policy_s)
        move = self.dynamics.move(self.pose, nxt)
        self.physics_steps += move.physics_steps
        bbox, contact = move.bbox, move.contact
        self.bbox_crossings += bbox
        self.contacts += contact
        reason = self.collider.end_reason(bbox, contact)
        if reason is not None:
            self.end = reason
            self.sim_s.append(time.perf_counter() - t0)
            return StepResult(self.obs, 0, 0, 0, reason, bbox, contact, nxt)
        self.pose = move.pose
        self.velocity_mps, self.yaw_rate_rps = move.velocity_mps, move.yaw_rate_rps
        self.steps += 1
        obs, nv, ns, npaint = self._capture()
        self.obs = obs
        self.poses.append(self.pose.T_world_cam)
        self.new_v.append(nv)
        self.new_s.append(ns)
        self.new_p.append(npaint)
        self.stall = self.stall + 1 if nv < self.fc.stall_voxels else 0
        turned = cmd.blocked and cmd.goto_px is None
        self.turns_blocked = self.turns_blocked + 1 if turned else 0
        self.turning = float(cmd.yaw_rad) if turned else None
        if self.turns_blocked >= self.max_blocked_turns:
            self.end = "blocked"
        elif self.stall >= self.fc.stall_steps:
            self.end = "stall"
        elif self.steps >= self.fc.max_steps:
            self.end = "max_steps"
        self.sim_s.append(time.perf_counter() - t0)
        return StepResult(obs, nv, ns, npaint, self.end, bbox, contact, nxt)

    def close(self) -> None:
        """Free the dynamics (a pybullet world); the record stays readable."""
        self.dynamics.close()

    def flight(self, policy: str) -> Flight:
        """The record of this flight so far, flown by ``policy`` (a name for its summary)."""
        fc, mode, index = self.fc, self.mode, self.index
        end = self.end
        assert end in END_REASONS, end
        P = np.stack(self.poses)
        pos = P[:, :3, 3]
        steps = len(P) - 1
        nvox = np.asarray(self.new_v, np.int64)
        new_s, blocked, pol_s, sim_s = self.new_s, self.blocked, self.policy_s, self.sim_s
        vmap, vox, painter, target = self.vmap, self.vox, self.painter, self.target
        summary = {
            "mode": mode,
            "policy": policy,
            "index": index,
            "scene_id": self.scene_id,
            "steps": steps,
            "end": end,
            "collision": end in COLLISION_ENDS,
            "bbox_crossings": int(self.bbox_crossings),
            "contacts": int(self.contacts),
            "blocked_steps": int(np.sum(blocked)),
            "new_voxels_per_pose": float(nvox[1:].mean()) if steps else None,
            "new_surface_per_pose": float(np.mean(new_s[1:])) if steps else None,
            "surface_seen_pct": vmap.surface_seen_pct,
            "surface_seen_pct_at": coverage_at(np.asarray(new_s), vox.n_surface, fc.coverage_at),
            "surface_voxels": vox.n_surface,
            "min_distance_to_target_m": float(np.linalg.norm(pos - target, axis=1).min()),
            "path_length_m": float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()),
            "painted_pct": painter.painted_pct if painter is not None else None,
            "policy_s": float(np.mean(pol_s)),
            "sim_s": float(np.mean(sim_s)),
            "step_s": float(np.mean(np.add(pol_s, sim_s))),
            "start": pos[0].tolist(),
            "target": target.tolist(),
        }
        return Flight(
            P,
            np.asarray(self.gotos, np.float32).reshape(-1, 2),
            np.asarray(self.lookats, np.float32).reshape(-1, 2),
            np.asarray(self.yaws, np.float64),
            np.asarray(blocked, bool),
            nvox,
            np.asarray(new_s, np.int64),
            np.asarray(self.new_p, np.int64),
            np.asarray(pol_s, np.float64),
            np.asarray(sim_s, np.float64),
            self.sim0_s,
            target,
            vmap.surface_seen,
            vox.grid.origin,
            np.asarray(vox.grid.shape, np.int64),
            vox.grid.voxel_m,
            summary,
        )


def coverage_at(new_surface: np.ndarray, n_surface: int, steps: list[int]) -> dict[str, float]:
    """Surface seen (percent of the scene's surface voxels) after each of ``steps`` moves;
    a flight that ended before keeps its last value. ``new_surface`` : (S + 1,) per pose,
    the start first."""
    seen = np.cumsum(np.asarray(new_surface, np.int64))
    pct = 100.0 * seen / n_surface if n_surface else np.zeros(len(seen))
    return {str(k): float(pct[min(k, len(pct) - 1)]) for k in steps}


def fly_one(
    plan: RunPlan, mode: str, policy: str, index: int, parts: FlightParts = SHIPPING
) -> Flight:
    """Fly flight ``index`` of ``policy`` in ``mode`` (``"3d"`` or ``"2d"``), its state (and
    its pilot's map) built from ``parts``."""
    man = plan.manifest
    sim = FlightSim(plan, mode, index, parts)
    try:
        pilot = make_policy(
            policy,
            man,
            sim.renderer,
            rng_for(man.run.seed, Stage.FLIGHTS, index, policy_slot(policy)),
            mode,
            parts,
        )
        obs = sim.reset()[0]
        while sim.end is None:
            t0 = time.perf_counter()
            cmd = blocked_rule(pilot.command(obs), obs, man.flights, sim.turning)
            obs = sim.step(cmd, policy_s=time.perf_counter() - t0).obs
        return sim.flight(policy)
    finally:
        sim.close()


def _yaw_between(a: Pose, b: Pose) -> float:
    fa, fb = a.R[:, 2], b.R[:, 2]
    return float(
        np.remainder(np.arctan2(fb[1], fb[0]) - np.arctan2(fa[1], fa[0]) + np.pi, 2 * np.pi) - np.pi
    )


# -- files, keys and the task -------------------------------------------------------------
def policy_dir(name: str) -> str:
    """The folder name of a policy's flights: the name itself when it is a plain word, else
    a cleaned name plus the crc32 of the full name (a model's path)."""
    if re.fullmatch(r"[A-Za-z0-9._-]+", name):
        return name
    spec = model_spec(name)
    stem = Path(spec[0]).stem if spec else name
    clean = re.sub(r"[^A-Za-z0-9._-]+", "-", f"{name.split(':')[0]}-{stem}").strip("-")
    return f"{clean}-{zlib.crc32(name.encode()):08x}"


def flight_path(out: Path, mode: str, policy: str, index: int) -> Path:
    return Path(out) / "flights" / mode / policy_dir(policy) / f"flight-{index:05d}.npz"


def flight_key(man: Manifest, mode: str, policy: str) -> str:
    """What a finished flight was made from: the dataset manifest's hash, the ``[flights]``
    settings a flight depends on (not how many flights, which policies or modes), the mode,
    the policy, and for a model its checkpoint's size and modification time."""
    fc = man.flights.model_dump(mode="json")
    for k in ("count", "policies", "modes"):
        fc.pop(k)
    rec: dict = {"manifest": man.hash(), "flights": fc, "mode": mode, "policy": policy}
    spec = model_spec(policy)
    if spec is not None:
        st = Path(spec[0]).stat()
        rec["checkpoint"] = [st.st_size, st.st_mtime_ns]
    return hashlib.sha256(json.dumps(rec, sort_keys=True).encode()).hexdigest()


def read_summary(path: Path, key: str) -> dict | None:
    """A finished flight's summary, or None when ``path`` is missing, unreadable or was made
    with another key."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            rec: dict = json.loads(str(z["summary"]))
            rec["step_times"] = (z["policy_s"] + z["sim_s"]).tolist()
            rec["policy_times"] = z["policy_s"].tolist()
            rec["sim_times"] = z["sim_s"].tolist()
            return rec
    except (OSError, ValueError, KeyError):
        return None


def flight_task(plan: RunPlan, mode: str, policy: str, index: int, key: str) -> dict:
    """Fly one flight and write its ``.npz`` (atomically: the file is its completion
    marker); returns its summary with its step times."""
    f = fly_one(plan, mode, policy, index)
    path = flight_path(Path(str(plan.out)), mode, policy, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_npz(path, f.arrays(key))
    rec = dict(f.summary)
    rec["step_times"] = (f.policy_s + f.sim_s).tolist()
    rec["policy_times"] = f.policy_s.tolist()
    rec["sim_times"] = f.sim_s.tolist()
    return rec
