"""``ExplorationEnv``: the paper's test flights as a Gymnasium environment.

Each episode is one :class:`~datafactory.flights.fly.FlightSim`, the world ``datafactory
fly`` steps, so an episode flown with a pilot's commands is that pilot's flight, bit for
bit (tested). What the pieces are:

- **Scenes**: the manifest's ``[scenes]`` (built from its ``[run] seed``), written once
  by :func:`~datafactory.pipeline.prepare_scenes` into ``out`` (default
  ``$DATAFACTORY_CACHE/env/<manifest hash>``, ``DATAFACTORY_CACHE`` defaulting to
  ``~/.cache/datafactory``; a lock lets parallel environments share it).
- **Seeds and episodes**: episode ``i`` of seed ``s`` is flight ``i`` of ``datafactory
  fly`` with ``[run] seed = s`` over the same scenes: its start, target, scene
  (``[scenes] draw``) and paint probes come from ``rng_for(s, FLIGHTS, i, slot)``.
  ``reset(seed=s)`` starts at episode 0 of seed ``s``; ``reset()`` goes on to the next
  episode (the first ``reset()`` without a seed is episode 0 of the manifest's own seed,
  so the episodes are ``fly``'s flights 0, 1, 2, ...); ``options={"episode": i}`` jumps.
- **Action**: the paper's Goto and Lookat pixels, ``Box(4,)`` float32
  ``(goto_x, goto_y, lookat_x, lookat_y)`` in pixels (x right, y down, pixel centres at
  integers, so ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``; values outside are clipped). With
  ``blocked_action=True`` a fifth component in ``[0, 1]`` says the agent is blocked
  when at least 0.5: the flight then does what ``[flights] blocked`` says (``turn``: a
  turn in place toward the deeper half of the view; ``fallback``: fly the pixels), the
  same rule ``fly`` applies to a blocked pilot, so the teacher's flights replay exactly.
- **Observation**: ``{"rgb": (H, W, 3) uint8, "depth": (H, W) float32 metres along the
  pixel ray (0 = no hit), "pose": (4, 4) float64 T_world_cam}`` (OpenCV camera axes,
  world z up); with ``state=True`` also ``"state": (4,) float32 (vx, vy, vz, yaw_rate)``,
  the body's world velocity (m/s) and yaw rate (rad/s, + = left) when the view was taken
  (``[flights] dynamics = "pybullet"``; zeros under ``kinematic``, whose camera jumps).
  ``rgb`` and ``depth`` are what the sensor reads (``[camera.noise]``, or ``noise=``
  overriding its settings: depth noise and dropout, RGB noise, motion blur over
  ``exposure_s`` from the body's motion; :mod:`datafactory.render.sensor`); the reward
  and the metrics measure the exact view, so noise changes what a pilot sees, not how
  it is scored.
- **Reward**: ``reward=`` one of :data:`REWARDS`, what the new capture saw for the first
  time: ``"new_surface"`` (default; surface voxels of the ``[flights] voxel_m`` map),
  ``"new_voxels"`` (every voxel a ray passed or hit), ``"new_painted"`` (paint probes,
  ``[flights] painted_samples``). 0 on the step that collides.
- **Ends**: ``terminated`` when the flight ended by :data:`TERMINATING` (a collision,
  ``bbox`` or ``contact``, or ``blocked``); ``truncated`` by the step cap or the stall
  rule (``max_steps``, ``stall``). ``info["end"]`` says which; at the end
  ``info["metrics"]`` is the flight's summary (``flights.json``'s per-flight metrics,
  without its timings, which are not reproducible).
- **Dynamics**: ``[flights] dynamics`` (``flights={"dynamics": "pybullet"}`` overrides
  any ``[flights]`` setting).
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from datafactory.config import derive
from datafactory.errors import ManifestError
from datafactory.flights.fly import COLLISION_ENDS, FlightSim, StepResult, blocked_rule
from datafactory.flights.motion import Command
from datafactory.io.atomic import write_json
from datafactory.manifest import MAX_SEED, Manifest, load_manifest, parse_manifest
from datafactory.pipeline import RunPlan, make_plan, prepare_scenes

REWARDS: dict[str, Callable[[StepResult], float]] = {
    "new_surface": lambda r: float(r.new_surface),
    "new_voxels": lambda r: float(r.new_voxels),
    "new_painted": lambda r: float(r.new_painted),
}
"""``reward=`` name -> the reward of one step."""

TERMINATING: tuple[str, ...] = (*COLLISION_ENDS, "blocked")
"""Ends that are the episode's own outcome (``terminated``); the others (the step cap, the
stall rule) cut it short (``truncated``)."""

UNTIMED = ("policy_s", "sim_s", "step_s")
"""Summary keys left out of ``info["metrics"]``: wall-clock times."""


def default_out(man: Manifest) -> Path:
    """Where an environment's scenes are written when no ``out`` is given."""
    root = Path(os.environ.get("DATAFACTORY_CACHE", "~/.cache/datafactory")).expanduser()
    return root / "env" / man.hash()[:16]


def _manifest(
    manifest: str | Path | Manifest | dict, flights: dict | None, noise: dict | None = None
) -> Manifest:
    if isinstance(manifest, Manifest):
        man = manifest
    elif isinstance(manifest, dict):
        man = parse_manifest(manifest)
    else:
        man = load_manifest(manifest)
    if flights:
        data = man.model_dump(mode="json")
        data["flights"] = {**data["flights"], **flights}
        man = parse_manifest(data, "ExplorationEnv(flights=...)")
    if noise:
        data = man.model_dump(mode="json")
        data["camera"]["noise"] = {**data["camera"]["noise"], **noise}
        man = parse_manifest(data, "ExplorationEnv(noise=...)")
    return man


def command_action(cmd: Command, blocked_action: bool = True) -> np.ndarray:
    """The action that flies ``cmd`` (a pilot's pixel command): (4,) or, with
    ``blocked_action``, (5,) float32. A command without pixels (a turn in place) has no
    action: a pilot's blocked turn is its pixels with the blocked flag."""
    if cmd.goto_px is None or cmd.lookat_px is None:
        raise ValueError("a command without Goto and Lookat pixels is not an action")
    parts = [np.asarray(cmd.goto_px, np.float32), np.asarray(cmd.lookat_px, np.float32)]
    if blocked_action:
        parts.append(np.array([1.0 if cmd.blocked else 0.0], np.float32))
    return np.concatenate(parts)


def body_state(sim: FlightSim) -> np.ndarray:
    """(4,) float32 ``(vx, vy, vz, yaw_rate)``: the body's world velocity (m/s) and yaw rate
    (rad/s) when its current view was taken (zeros under ``kinematic``)."""
    return np.append(sim.velocity_mps, sim.yaw_rate_rps).astype(np.float32)


class ExplorationEnv(gym.Env[dict, np.ndarray]):
    """The paper's exploration flights as a Gymnasium environment (the module doc).

    Parameters
    ----------
    manifest : a manifest file, a :class:`Manifest` or its dict: ``[scenes]``,
        ``[camera]``, ``[poses]``, ``[labels]`` (the teacher) and ``[flights]``.
    mode : ``"3d"`` or ``"2d"`` (a level camera at its start height).
    out : the folder the scenes are written to (and read from); see :func:`default_out`.
    reward : a key of :data:`REWARDS`.
    blocked_action : add the fifth, "blocked", component to the action.
    flights : ``[flights]`` settings that override the manifest's.
    noise : ``[camera.noise]`` settings that override the manifest's (``{"depth": True,
        "rgb": True, "exposure_s": 0.02}``).
    state : add the ``"state"`` key (the body's velocity and yaw rate) to the observation.
    render_mode : ``"rgb_array"`` (``render()`` returns the current RGB frame) or None.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(
        self,
        manifest: str | Path | Manifest | dict,
        mode: str = "3d",
        out: str | Path | None = None,
        reward: str = "new_surface",
        blocked_action: bool = False,
        flights: dict | None = None,
        render_mode: str | None = "rgb_array",
        noise: dict | None = None,
        state: bool = False,
    ) -> None:
        man = _manifest(manifest, flights, noise)
        if mode not in ("3d", "2d"):
            raise ManifestError(f"ExplorationEnv mode {mode!r}: accepted: '3d', '2d'")
        if reward not in REWARDS:
            raise ManifestError(f"ExplorationEnv reward {reward!r}: accepted: {', '.join(REWARDS)}")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ManifestError(f"ExplorationEnv render_mode {render_mode!r}: 'rgb_array' or None")
        self.man, self.mode, self.reward_name = man, mode, reward
        self.blocked_action, self.render_mode, self.state = blocked_action, render_mode, state
        folder = Path(out) if out is not None else default_out(man)
        self.plan = self._prepare(man, folder)
        w, h = man.camera.width, man.camera.height
        hi = [w - 0.5, h - 0.5, w - 0.5, h - 0.5] + ([1.0] if blocked_action else [])
        lo = [-0.5] * 4 + ([0.0] if blocked_action else [])
        self.action_box = spaces.Box(np.array(lo, np.float32), np.array(hi, np.float32))
        self.action_space = self.action_box
        obs_spaces: dict[str, spaces.Space] = {
            "rgb": spaces.Box(0, 255, (h, w, 3), np.uint8),
            "depth": spaces.Box(0.0, np.inf, (h, w), np.float32),
            "pose": spaces.Box(-np.inf, np.inf, (4, 4), np.float64),
        }
        if state:
            obs_spaces["state"] = spaces.Box(-np.inf, np.inf, (4,), np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self.run_seed = man.run.seed
        self.episode = -1
        self.sim: FlightSim | None = None

    @staticmethod
    def _prepare(man: Manifest, folder: Path) -> RunPlan:
        """Write the scenes into ``folder`` once, refusing one that holds other scenes
        (``env-scenes.json`` records what they were made from)."""
        folder.mkdir(parents=True, exist_ok=True)
        made_from = {
            "seed": man.run.seed,
            "scenes": man.scenes.model_dump(mode="json"),
            "delta_e_threshold": man.labels.delta_e_threshold,
        }
        record = folder / "env-scenes.json"
        # environments made at once (a vector env) build the scenes once, one at a time
        with open(folder / ".env.lock", "a+") as fh:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
            if record.is_file() and json.loads(record.read_text()) != made_from:
                raise ManifestError(
                    f"ExplorationEnv out={folder}: holds the scenes of another [run] seed or "
                    f"[scenes] ({record}); give another out, or none (a cache folder per "
                    "manifest)"
                )
            scenes = prepare_scenes(man, folder)
            write_json(record, made_from)
        return make_plan(man, folder.resolve(), scenes)

    def plan_for(self, seed: int) -> RunPlan:
        """The plan of seed ``seed``: the manifest's scenes, ``[run] seed = seed``."""
        if seed == self.man.run.seed:
            return self.plan
        return replace(self.plan, manifest=derive(self.man, run={"seed": seed}))

    def _obs(self) -> dict[str, np.ndarray]:
        assert self.sim is not None and self.sim.obs is not None
        o = self.sim.obs  # copies: a caller may keep (and change) what it was given
        obs: dict[str, np.ndarray] = {
            "rgb": o.rgb.copy(),
            "depth": o.depth_m.copy(),
            "pose": o.pose.copy(),
        }
        if self.state:
            obs["state"] = body_state(self.sim)
        return obs

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            if not 0 <= int(seed) <= MAX_SEED:
                raise ValueError(f"seed {seed}: accepted 0 to {MAX_SEED}")
            self.run_seed, self.episode = int(seed), 0
        else:
            self.episode += 1
        if options and "episode" in options:
            self.episode = int(options["episode"])
        if self.sim is not None:
            self.sim.close()
        self.sim = FlightSim(self.plan_for(self.run_seed), self.mode, self.episode)
        _, nv, ns, npaint = self.sim.reset()
        info = {
            "seed": self.run_seed,
            "episode": self.episode,
            "scene_id": self.sim.scene_id,
            "target": self.sim.target.copy(),
            "new_voxels": nv,
            "new_surface": ns,
            "new_painted": npaint,
        }
        return self._obs(), info

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        sim = self.sim
        if sim is None or sim.obs is None or sim.end is not None:
            raise RuntimeError("step() before reset() or after the episode ended")
        a = np.clip(np.asarray(action, np.float32), self.action_box.low, self.action_box.high)
        blocked = bool(self.blocked_action and a[4] >= 0.5)
        cmd = Command(a[0:2].copy(), a[2:4].copy(), blocked=blocked)
        r = sim.step(blocked_rule(cmd, sim.obs, self.man.flights, sim.turning))
        reward, terminated, truncated, info = step_outcome(sim, r, blocked, self.reward_name)
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:  # rgb_array only
        if self.render_mode is None or self.sim is None or self.sim.obs is None:
            return None
        return self.sim.obs.rgb.copy()

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None


def step_outcome(
    sim: FlightSim, r: StepResult, blocked: bool, reward_name: str
) -> tuple[float, bool, bool, dict[str, Any]]:
    """What a Gymnasium step returns but the observation, from ``sim`` after its step ``r``: the reward, whether
    the episode terminated or was truncated, and the info (the flight's metrics at its end,
    where the flight is closed). The single and the vectorised env share it."""
    info: dict[str, Any] = {
        "end": r.end,
        "steps": sim.steps,
        "new_voxels": r.new_voxels,
        "new_surface": r.new_surface,
        "new_painted": r.new_painted,
        "bbox": r.bbox,
        "contact": r.contact,
        "blocked": blocked,
        "physics_steps": sim.physics_steps,
        "surface_seen_pct": sim.vmap.surface_seen_pct,
    }
    if r.end is not None:
        summary = sim.flight("env").summary
        info["metrics"] = {k: v for k, v in summary.items() if k not in UNTIMED}
        sim.close()
    terminated = r.end in TERMINATING
    truncated = r.end is not None and not terminated
    return REWARDS[reward_name](r), terminated, truncated, info
