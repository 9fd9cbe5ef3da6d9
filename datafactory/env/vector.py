"""``ExplorationVectorEnv``: N exploration flights stepped in one process, their captures
rendered and counted in batched calls.

Reached the Gymnasium way (``datafactory.env`` registers the vector entry point)::

    envs = gymnasium.make_vec(
        "datafactory/Explore-v0", num_envs=32, vectorization_mode="vector_entry_point",
        manifest="manifests/flights-smoke.toml", mode="3d",
    )

It takes :class:`~datafactory.env.explore.ExplorationEnv`'s arguments and gives what a
:class:`gymnasium.vector.SyncVectorEnv` of N of them gives, step for step: the same
observations, rewards, ends and infos (``tests/env/test_vector.py``), with the same seeds
(``reset(seed=s)`` seeds env ``i`` with ``s + i``; a list gives each its own) and the same
autoreset (``autoreset_mode``: Gymnasium's ``NEXT_STEP`` by default, or ``SAME_STEP``,
which puts ``final_obs`` and ``final_info`` in the infos, as Stable-Baselines3 expects).

How a step runs: each flight's move is flown first (:meth:`BatchedSim.plan_move`: the
pilot's command, the dynamics, the collision test), then every capture of the step (the
moves that did not collide, and the starts of the episodes that reset) is rendered by
:func:`~datafactory.env.batch.render_many`, one call per scene, and walked through the
voxel maps by :func:`~datafactory.env.batch.integrate_many`, one call; then each flight's
:meth:`~datafactory.flights.fly.FlightSim.step` records the step, reading the move, the
frame and the counts made for it. So the flight logic is ``FlightSim``'s own, and only the
expensive parts are batched.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from datafactory.camera import Intrinsics, Pose
from datafactory.env.batch import integrate_many, render_many
from datafactory.env.explore import ExplorationEnv, body_state, step_outcome
from datafactory.flights.dynamics import Dynamics, Move
from datafactory.flights.fly import FlightSim, blocked_rule
from datafactory.flights.motion import Collider, Command, next_pose
from datafactory.flights.policies import FlightParts
from datafactory.flights.voxels import VoxelMap
from datafactory.manifest import MAX_SEED, Manifest
from datafactory.pipeline import RunPlan
from datafactory.render.base import Frame, PaintOverlay, Renderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.types import F32


class PresetVoxelMap(VoxelMap):
    """A flight's voxel map whose next :meth:`integrate` returns counts made for it by
    :func:`~datafactory.env.batch.integrate_many` (which marked the voxels already)."""

    def __init__(self, vox: Any, stride: int = 1) -> None:
        super().__init__(vox, stride)
        self.counts: tuple[int, int] | None = None

    def integrate(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> tuple[int, int]:
        if self.counts is None:
            return super().integrate(depth_m, intr, pose)
        counts, self.counts = self.counts, None
        return counts


class _FrameSlot:
    """What a :class:`BatchedSim`'s capture renders with: the frame rendered for it."""

    def __init__(self, source: Renderer) -> None:
        self.source = source
        self.frame: Frame | None = None
        self.pose: Pose | None = None

    @property
    def scene(self) -> SceneMesh:
        return self.source.scene

    def render(self, intr: Intrinsics, pose: Pose, overlay: PaintOverlay | None = None) -> Frame:
        frame, at = self.frame, self.pose
        assert frame is not None and at is not None and overlay is None, "a frame was made"
        assert np.array_equal(at.T_world_cam, pose.T_world_cam), "for this pose"
        self.frame = self.pose = None
        return frame


class _PresetDynamics:
    """A flight's dynamics whose next :meth:`move` is the one :meth:`BatchedSim.plan_move`
    flew already."""

    def __init__(self, inner: Dynamics) -> None:
        self.inner = inner
        self.body_radius_m = inner.body_radius_m
        self.preset: tuple[Pose, Move] | None = None

    def start(self, pose: Pose, collider: Collider) -> None:
        self.inner.start(pose, collider)

    def move(self, pose: Pose, commanded: Pose) -> Move:
        assert self.preset is not None, "plan_move before step"
        asked, move = self.preset
        assert np.array_equal(asked.T_world_cam, commanded.T_world_cam), "the planned move"
        self.preset = None
        return move

    def close(self) -> None:
        self.inner.close()


class BatchedSim(FlightSim):
    """A :class:`FlightSim` whose moves are flown ahead (:meth:`plan_move`) and whose captures
    read frames and counts made for a whole batch (:func:`capture_batch`)."""

    def __init__(self, plan: RunPlan, mode: str, index: int) -> None:
        super().__init__(plan, mode, index, FlightParts(voxel_map=PresetVoxelMap))
        self.source = self.renderer
        self.frames = _FrameSlot(self.renderer)
        self.renderer = cast(Renderer, self.frames)  # the only call left: render
        self.moves = _PresetDynamics(self.dynamics)
        self.dynamics = self.moves
        assert isinstance(self.vmap, PresetVoxelMap)
        self.pmap: PresetVoxelMap = self.vmap

    def plan_move(self, cmd: Command) -> Pose | None:
        """Fly ``cmd`` (as :func:`blocked_rule` resolved it) now, as :meth:`step` would: the
        pose to capture, or None when the move collides (no capture)."""
        nxt = next_pose(
            self.pose, cmd, self.intr, self.fc.step_m, self.man.camera.fov_deg, self.level
        )
        move = self.moves.inner.move(self.pose, nxt)
        self.moves.preset = (nxt, move)
        if self.collider.end_reason(move.bbox, move.contact) is not None:
            return None
        return move.pose


def capture_batch(sims: Sequence[BatchedSim], poses: Sequence[Pose], threads: int = 0) -> None:
    """Render and count the captures of ``sims`` at ``poses``, in one call per scene for the
    views and one per scene for the maps (over ``threads`` threads, 1 = serial); each sim's
    next capture reads its own."""
    if not sims:
        return
    intr = sims[0].intr
    groups: dict[int, list[int]] = {}
    for k, s in enumerate(sims):
        groups.setdefault(id(s.source), []).append(k)
    frames: list[Frame | None] = [None] * len(sims)
    for ks in groups.values():
        made = render_many(sims[ks[0]].source, intr, [poses[k] for k in ks], threads)
        for k, f in zip(ks, made, strict=True):
            frames[k] = f
    done = [f for f in frames if f is not None]
    assert len(done) == len(sims)
    depths = [f.depth_m for f in done]
    counts = integrate_many([s.pmap for s in sims], depths, intr, poses, threads)
    for s, f, p, c in zip(sims, done, poses, counts, strict=True):
        s.frames.frame, s.frames.pose = f, p
        s.pmap.counts = (int(c[0]), int(c[1]))


def _autoreset_mode(mode: str | AutoresetMode) -> AutoresetMode:
    """Gymnasium's mode, by value (``"NextStep"``) or by name (``"next_step"``)."""
    if isinstance(mode, str) and mode.upper() in AutoresetMode.__members__:
        return AutoresetMode[mode.upper()]
    return AutoresetMode(mode)


class ExplorationVectorEnv(VectorEnv):
    """``num_envs`` exploration flights in one process (the module doc). ``autoreset_mode``:
    Gymnasium's ``NEXT_STEP`` or ``SAME_STEP``; ``threads``: the batched captures' threads
    (0 = numba's, one per core; 1, serial, by default: on 2 cores shared with other jobs
    numba's threads gave from 0.6 to 1.3 times the serial rate at 32 envs); the other
    parameters are :class:`~datafactory.env.explore.ExplorationEnv`'s."""

    metadata = {"render_modes": ["rgb_array"], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        manifest: str | Path | Manifest | dict,
        mode: str = "3d",
        out: str | Path | None = None,
        reward: str = "new_surface",
        blocked_action: bool = False,
        flights: dict | None = None,
        render_mode: str | None = "rgb_array",
        noise: dict | None = None,
        state: bool = False,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        threads: int = 1,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs {num_envs}: at least 1")
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        if self.autoreset_mode == AutoresetMode.DISABLED:
            raise ValueError("autoreset_mode: NEXT_STEP or SAME_STEP")
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        # one single env holds the plan, the spaces and the argument checks
        self.single = ExplorationEnv(
            manifest, mode, out, reward, blocked_action, flights, render_mode, noise, state
        )
        self.threads = threads
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_observation_space = self.single.observation_space
        self.single_action_space = self.single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.run_seeds = [self.single.run_seed] * num_envs
        self.episodes = [-1] * num_envs
        self.sims: list[BatchedSim | None] = [None] * num_envs
        self._autoreset = np.zeros(num_envs, bool)
        self._plans: dict[int, RunPlan] = {}

    # -- episodes ----------------------------------------------------------------
    def _plan(self, seed: int) -> RunPlan:
        """:meth:`ExplorationEnv.plan_for`, once per seed (a derived manifest is validated
        again, about half a millisecond: a tenth of a random flight's step)."""
        plan = self._plans.get(seed)
        if plan is None:
            plan = self._plans[seed] = self.single.plan_for(seed)
        return plan

    def _start(self, i: int, seed: int | None, options: dict[str, Any] | None) -> BatchedSim:
        """Slot ``i``'s next episode, as :meth:`ExplorationEnv.reset` picks it (not captured)."""
        if seed is not None:
            if not 0 <= int(seed) <= MAX_SEED:
                raise ValueError(f"seed {seed}: accepted 0 to {MAX_SEED}")
            self.run_seeds[i], self.episodes[i] = int(seed), 0
        else:
            self.episodes[i] += 1
        if options and "episode" in options:
            self.episodes[i] = int(options["episode"])
        old = self.sims[i]
        if old is not None:
            old.close()
        sim = BatchedSim(self._plan(self.run_seeds[i]), self.single.mode, self.episodes[i])
        self.sims[i] = sim
        return sim

    def _started(self, i: int) -> dict[str, Any]:
        sim = self.sims[i]
        assert sim is not None
        _, nv, ns, npaint = sim.reset()
        return {
            "seed": self.run_seeds[i],
            "episode": self.episodes[i],
            "scene_id": sim.scene_id,
            "target": sim.target.copy(),
            "new_voxels": nv,
            "new_surface": ns,
            "new_painted": npaint,
        }

    def _obs(self, i: int) -> dict[str, np.ndarray]:
        sim = self.sims[i]
        assert sim is not None and sim.obs is not None
        o = sim.obs
        obs: dict[str, np.ndarray] = {"rgb": o.rgb, "depth": o.depth_m, "pose": o.pose}
        if self.single.state:
            obs["state"] = body_state(sim)
        return obs

    def _batch(self, per_env: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
        return {k: np.stack([o[k] for o in per_env]) for k in per_env[0]}

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        n = self.num_envs
        seeds: list[int | None]
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, int):
            seeds = [seed + i for i in range(n)]
        else:
            seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"{len(seeds)} seeds for num_envs={n}")
        options = dict(options) if options else None
        mask = np.ones(n, bool)
        if options is not None and "reset_mask" in options:
            mask = np.asarray(options.pop("reset_mask"), bool)
            if mask.shape != (n,):
                raise ValueError(f"options['reset_mask']: shape ({n},), got {mask.shape}")
        slots = [i for i in range(n) if mask[i]]
        sims = [self._start(i, seeds[i], options) for i in slots]
        capture_batch(sims, [s.pose for s in sims], self.threads)
        infos: dict[str, Any] = {}
        for i in slots:
            infos = self._add_info(infos, self._started(i), i)
            self._autoreset[i] = False
        if any(s is None for s in self.sims):
            raise RuntimeError("reset with reset_mask before a first full reset")
        return self._batch([self._obs(i) for i in range(n)]), infos

    # -- steps -------------------------------------------------------------------
    def _command(self, sim: FlightSim, action: np.ndarray) -> tuple[Command, bool]:
        box = self.single.action_box
        a = np.clip(np.asarray(action, np.float32), box.low, box.high)
        blocked = bool(self.single.blocked_action and a[4] >= 0.5)
        cmd = Command(a[0:2].copy(), a[2:4].copy(), blocked=blocked)
        assert sim.obs is not None
        return blocked_rule(cmd, sim.obs, sim.fc, sim.turning), blocked

    def _recorded(
        self, i: int, cmd: Command, blocked: bool
    ) -> tuple[float, bool, bool, dict[str, Any]]:
        """Slot ``i``'s :meth:`FlightSim.step` (its move and capture made): what
        :meth:`ExplorationEnv.step` returns but the observation."""
        sim = self.sims[i]
        assert sim is not None
        return step_outcome(sim, sim.step(cmd), blocked, self.single.reward_name)

    def step(
        self, actions: np.ndarray
    ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        n = self.num_envs
        actions = np.asarray(actions)
        if any(s is None for s in self.sims):
            raise RuntimeError("step() before reset()")
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        resets = [i for i in range(n) if next_step and self._autoreset[i]]
        moving = [i for i in range(n) if not (next_step and self._autoreset[i])]
        # the moves first (dynamics and collisions), then every capture of the step at once
        cmds: dict[int, tuple[Command, bool]] = {}
        capture: list[tuple[BatchedSim, Pose]] = []
        for i in moving:
            sim = self.sims[i]
            assert sim is not None
            if sim.obs is None or sim.end is not None:
                raise RuntimeError(f"env {i}: step() after its episode ended (reset it)")
            cmds[i] = self._command(sim, actions[i])
            pose = sim.plan_move(cmds[i][0])
            if pose is not None:
                capture.append((sim, pose))
        started = [self._start(i, None, None) for i in resets]
        capture += [(s, s.pose) for s in started]
        capture_batch([s for s, _ in capture], [p for _, p in capture], self.threads)

        rewards = np.zeros(n, np.float64)
        terms = np.zeros(n, bool)
        truncs = np.zeros(n, bool)
        per_env: list[dict[str, Any]] = [{} for _ in range(n)]
        for i in resets:
            per_env[i] = self._started(i)
        for i in moving:
            rewards[i], terms[i], truncs[i], per_env[i] = self._recorded(i, *cmds[i])
        obs = [self._obs(i) for i in range(n)]
        infos: dict[str, Any] = {}
        if not next_step:  # SAME_STEP: an ended episode's last view, then the next one's start
            ended = [i for i in moving if terms[i] or truncs[i]]
            for i in ended:
                final = {k: v.copy() for k, v in obs[i].items()}
                infos = self._add_info(infos, {"final_obs": final, "final_info": per_env[i]}, i)
            fresh = [self._start(i, None, None) for i in ended]
            capture_batch(fresh, [s.pose for s in fresh], self.threads)
            for i in ended:
                per_env[i] = self._started(i)
                obs[i] = self._obs(i)
        for i in range(n):
            infos = self._add_info(infos, per_env[i], i)
        self._autoreset = terms | truncs
        return self._batch(obs), rewards, terms, truncs, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        if self.render_mode is None:
            return None
        return tuple(s.obs.rgb.copy() for s in self.sims if s is not None and s.obs is not None)

    def close_extras(self, **kwargs: Any) -> None:
        for s in self.sims:
            if s is not None:
                s.close()
        self.sims = [None] * self.num_envs
        self.single.close()
