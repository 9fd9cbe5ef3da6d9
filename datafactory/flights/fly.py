"""One test flight (:func:`fly_one`), the task an executor maps (:func:`flight_task`).

A flight is a pure function of (manifest, mode, policy, flight index): its start pose,
its target and every draw of its policy come from
``rng_for(run seed, Stage.FLIGHTS, flight index, slot)``, so it is the same whichever
worker flies it. The start and target do not depend on the policy: every policy flies
from the same starts toward the same targets (and both modes from the same positions).

The protocol (the paper's "Experimental settings"): capture RGB-D; the pilot commands;
the camera moves (:func:`datafactory.flights.motion.next_pose`); a move that collides
ends the flight where it was (the pose is not reached); otherwise the new pose is
captured and its rays update the voxel map. The flight also ends after ``max_steps``
moves, or when fewer than ``stall_voxels`` new voxels were seen at each of the last
``stall_steps`` poses.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datafactory.camera import Pose
from datafactory.errors import SceneError
from datafactory.flights.motion import Collider, next_pose
from datafactory.flights.painted import PaintedSurface, surface_probes
from datafactory.flights.policies import Observation, make_policy, model_spec
from datafactory.flights.scene import per_scene, scene_boxes, scene_voxels
from datafactory.flights.voxels import VoxelMap
from datafactory.io.atomic import write_npz
from datafactory.manifest import Manifest
from datafactory.pipeline import RunPlan, renderer_for
from datafactory.render.base import Renderer
from datafactory.seeding import Stage, rng_for
from datafactory.stages.poses import free_space_mask, sample_poses
from datafactory.types import F64

START_SLOT, TARGET_SLOT, PROBE_SLOT = 0, 1, 2
"""``sample_id`` of the flight's start pose and target, and of a scene's paint probes
(drawn per scene id, so no flight index ever uses slot 2)."""
POLICY_SLOT0 = 3
"""A policy's generator: slot ``3 + crc32(name)``."""

FLIGHT_FORMAT = 1


def policy_slot(name: str) -> int:
    return POLICY_SLOT0 + zlib.crc32(name.encode())


def start_pose(renderer: Renderer, man: Manifest, mode: str, index: int) -> Pose:
    """A collision-free enclosed pose from ``(seed, FLIGHTS, index, 0)``: the pose sampler's
    (``[poses]``), level in the 2D mode (the same position and yaw in both modes)."""
    cfg = man.poses
    if mode == "2d":
        cfg = cfg.model_copy(update={"pitch_deg": (0.0, 0.0), "roll_deg": (0.0, 0.0)})
    rng = rng_for(man.run.seed, Stage.FLIGHTS, index, START_SLOT)
    return Pose(sample_poses(renderer, renderer.scene.bounds, cfg, 1, rng).poses[0])


def target_point(renderer: Renderer, man: Manifest, mode: str, start: F64, index: int) -> F64:
    """(3,) float64 a random point of free space (``[poses] clearance_m`` from every
    surface, enclosed); in the 2D mode at the start's height."""
    rng = rng_for(man.run.seed, Stage.FLIGHTS, index, TARGET_SLOT)
    c = man.poses.clearance_m
    lo, hi = renderer.scene.bounds[0] + c, renderer.scene.bounds[1] - c
    tried = 0
    while tried <= man.poses.max_attempts:
        pts = lo + rng.random((64, 3)) * (hi - lo)
        if mode == "2d":
            pts[:, 2] = start[2]
        _, free = free_space_mask(renderer, pts, c)
        ok = np.flatnonzero(free)
        if ok.size:
            return pts[ok[0]]
        tried += len(pts)
    raise SceneError(
        f"flight {index}: no free target point in {tried} draws ([poses] clearance_m = {c})"
    )


@dataclass(frozen=True)
class Flight:
    """One flight. S = moves made, C = commands given (S, or S + 1 when the last collided).

    poses : (S + 1, 4, 4) float64 T_world_cam, the start first.
    goto, lookat : (C, 2) float32 pixels commanded, NaN where the command had none.
    yaw_rad : (C,) float64 yaw turned (radians, + = left).
    new_voxels, new_surface, new_painted : (S + 1,) int64 per pose, the start first.
    policy_s, sim_s : (C,) float64 seconds: the pilot; the move, collision test, capture
        and map updates that followed. sim0_s: the start's capture and map update.
    target : (3,) float64 metres. surface_seen : flat ids of the surface voxels seen.
    summary : the per-flight metrics (JSON-able).
    """

    poses: F64
    goto: np.ndarray
    lookat: np.ndarray
    yaw_rad: F64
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
            "poses": self.poses,
            "goto": self.goto,
            "lookat": self.lookat,
            "yaw_rad": self.yaw_rad,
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


def fly_one(plan: RunPlan, mode: str, policy: str, index: int) -> Flight:
    """Fly flight ``index`` of ``policy`` in ``mode`` (``"3d"`` or ``"2d"``)."""
    man = plan.manifest
    fc = man.flights
    intr = plan.intrinsics
    scene_id = plan.scene_for_shard(index)
    renderer = renderer_for(plan, scene_id)
    level = mode == "2d"

    pose = start_pose(renderer, man, mode, index)
    target = target_point(renderer, man, mode, pose.t, index)
    vox = scene_voxels(renderer.scene, fc.voxel_m)
    vmap = VoxelMap(vox, fc.ray_stride)
    collider = Collider.for_start(
        renderer, scene_boxes(renderer.scene), pose.t, fc.collision, fc.collision_margin_m
    )
    painter = None
    if fc.painted_samples:
        probes = per_scene(
            renderer.scene,
            ("probes", fc.painted_samples, man.run.seed, scene_id),
            lambda: surface_probes(
                renderer,
                fc.painted_samples,
                rng_for(man.run.seed, Stage.FLIGHTS, scene_id, PROBE_SLOT),
            ),
        )
        painter = PaintedSurface(renderer, probes, man.labels, intr)
    pilot = make_policy(
        policy,
        man,
        renderer,
        rng_for(man.run.seed, Stage.FLIGHTS, index, policy_slot(policy)),
        mode,
    )

    def observe(p: Pose) -> tuple[Observation, int, int, int]:
        frame = renderer.render(intr, p)
        nv, ns = vmap.integrate(frame.depth_m, intr, p)
        npaint = painter.add(frame.depth_m, p) if painter is not None else 0
        return Observation(frame.rgb, frame.depth_m, p.T_world_cam, intr, 0), nv, ns, npaint

    t0 = time.perf_counter()
    obs, nv, ns, npaint = observe(pose)
    sim0 = time.perf_counter() - t0
    poses, new_v, new_s, new_p = [pose.T_world_cam], [nv], [ns], [npaint]
    gotos, lookats, yaws, pol_s, sim_s = [], [], [], [], []
    end, bbox_crossings, contacts, stall = "max_steps", 0, 0, 0
    for step in range(fc.max_steps):
        obs = Observation(obs.rgb, obs.depth_m, obs.pose, intr, step)
        t0 = time.perf_counter()
        cmd = pilot.command(obs)
        t1 = time.perf_counter()
        nxt = next_pose(pose, cmd, intr, fc.step_m, man.camera.fov_deg, level)
        bbox, contact = collider.check(pose.t, nxt.t)
        bbox_crossings += bbox
        contacts += contact
        gotos.append(cmd.goto_px if cmd.goto_px is not None else _nan2())
        lookats.append(cmd.lookat_px if cmd.lookat_px is not None else _nan2())
        yaws.append(_yaw_between(pose, nxt))
        pol_s.append(t1 - t0)
        if collider.ends_flight(bbox, contact):
            sim_s.append(time.perf_counter() - t1)
            end = "collision"
            break
        pose = nxt
        obs, nv, ns, npaint = observe(pose)
        sim_s.append(time.perf_counter() - t1)
        poses.append(pose.T_world_cam)
        new_v.append(nv)
        new_s.append(ns)
        new_p.append(npaint)
        stall = stall + 1 if nv < fc.stall_voxels else 0
        if stall >= fc.stall_steps:
            end = "stall"
            break

    P = np.stack(poses)
    pos = P[:, :3, 3]
    steps = len(P) - 1
    nvox = np.asarray(new_v, np.int64)
    summary = {
        "mode": mode,
        "policy": policy,
        "index": index,
        "scene_id": scene_id,
        "steps": steps,
        "end": end,
        "collision": end == "collision",
        "bbox_crossings": int(bbox_crossings),
        "contacts": int(contacts),
        "new_voxels_per_pose": float(nvox[1:].mean()) if steps else None,
        "new_surface_per_pose": float(np.mean(new_s[1:])) if steps else None,
        "surface_seen_pct": vmap.surface_seen_pct,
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
        np.asarray(gotos, np.float32).reshape(-1, 2),
        np.asarray(lookats, np.float32).reshape(-1, 2),
        np.asarray(yaws, np.float64),
        nvox,
        np.asarray(new_s, np.int64),
        np.asarray(new_p, np.int64),
        np.asarray(pol_s, np.float64),
        np.asarray(sim_s, np.float64),
        sim0,
        target,
        vmap.surface_seen,
        vox.grid.origin,
        np.asarray(vox.grid.shape, np.int64),
        vox.grid.voxel_m,
        summary,
    )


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
    path = flight_path(Path(plan.out), mode, policy, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_npz(path, f.arrays(key))
    rec = dict(f.summary)
    rec["step_times"] = (f.policy_s + f.sim_s).tolist()
    rec["policy_times"] = f.policy_s.tolist()
    rec["sim_times"] = f.sim_s.tolist()
    return rec
