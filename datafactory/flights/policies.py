"""Who flies: the policies of the test flights, behind one seam.

Two small protocols:

- :class:`Policy`, the contract a trained model implements: an :class:`Observation` in,
  a Goto and a Lookat pixel out (each (2,) float32, x right, y down);
- :class:`Pilot`, what a flight calls each step: an observation in, a
  :class:`~datafactory.flights.motion.Command` out. A pixel policy becomes a pilot
  through :class:`PixelPilot`; the next-best-view baseline is a pilot of its own, since
  its rotations in place (25 degrees, 180 degrees) are not pixels.

:data:`POLICIES` maps a name to a factory ``(man, renderer, rng, mode) -> Pilot``: a new
policy is one class plus one line there. :func:`make_policy` also resolves
``model:PATH`` and ``model-gt-depth:PATH`` (a trained GoToNet checkpoint, with predicted
or ground-truth depth) through ``datafactory.train.policy.ModelPolicy``, imported only
then (it needs torch: the ``datafactory[train]`` extra). Policies that draw anything get
their own generator at construction; none reads global state.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.errors import DatafactoryError
from datafactory.flights.config import FlightsSection
from datafactory.flights.motion import Collider, Command, next_pose
from datafactory.flights.scene import scene_boxes, scene_voxels
from datafactory.flights.voxels import VoxelMap
from datafactory.labels import LabelConfig, label_sample
from datafactory.labels.weighting import deepest_pixel
from datafactory.manifest import Manifest
from datafactory.render.base import Renderer
from datafactory.stages.candidates import candidate_pixels, candidate_valid
from datafactory.types import F32, F64, U8


class PolicyError(DatafactoryError):
    """A policy name that cannot be flown (unknown, a missing checkpoint, a missing extra)."""


@dataclass(frozen=True)
class Observation:
    """What a policy sees at one step.

    rgb : (H, W, 3) uint8 sRGB; depth_m : (H, W) float32 metres along the pixel ray,
    0 = no hit; pose : (4, 4) float64 T_world_cam; intr : the camera; step : 0-based.
    """

    rgb: U8
    depth_m: F32
    pose: F64
    intr: Intrinsics
    step: int


class Policy(Protocol):
    """A pixel policy: the Goto and Lookat pixels, each (2,) float32 (x right, y down)."""

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]: ...


class Pilot(Protocol):
    """What a flight calls each step."""

    def command(self, obs: Observation) -> Command: ...


class PixelPilot:
    """A :class:`Policy` as a pilot: fly toward its Goto pixel, yaw toward its Lookat pixel."""

    def __init__(self, policy: Policy) -> None:
        self.policy = policy

    def command(self, obs: Observation) -> Command:
        goto, lookat = self.policy.act(obs)
        return Command.pixels(np.asarray(goto, np.float32), np.asarray(lookat, np.float32))


# -- built-in policies ------------------------------------------------------------------
class Teacher:
    """The factory's own labels at the current pose (what GoToNet imitates): the labeller
    ``[labels] method`` names, its grid one row in the 2D mode.

    In the 2D mode the labels lie on the centre row (the paper's 2D labels "lay on an 1D
    line"), but the labeller's non-exposing fallback takes the deepest pixel of the whole
    image, often a ceiling corner, whose ray flown horizontally runs into whatever is
    ahead; there the teacher takes the deepest pixel of the centre row instead.
    """

    def __init__(self, renderer: Renderer, cfg: LabelConfig, level: bool) -> None:
        self.renderer, self.cfg, self.level = renderer, cfg, level

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        lab = label_sample(self.renderer, obs.intr, obs.depth_m, obs.pose, self.cfg)
        if self.level and lab.non_exposing:
            p = deepest_on_row(obs.depth_m, obs.intr.cy)
            return p, p
        return lab.goto, lab.lookat


def deepest_on_row(depth_m: F32, y: float) -> F32:
    """(2,) float32 (x, y): the deepest pixel of the row through ``y`` (rounded half up; no
    hit is deepest), at height ``y`` itself."""
    row = int(np.clip(np.floor(y + 0.5), 0, depth_m.shape[0] - 1))
    x = deepest_pixel(depth_m[row : row + 1])[0]
    return np.array([x, y], np.float32)


class RandomPixels:
    """A uniformly random Goto and Lookat pixel each step."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        size = np.array([obs.intr.width, obs.intr.height], np.float64)
        goto, lookat = self.rng.random((2, 2)) * size - 0.5
        return goto.astype(np.float32), lookat.astype(np.float32)


class Forward:
    """The centre pixel; when that move would collide (its depth is under ``step_m`` plus
    the clearance, the labeller's validity rule), Goto and Lookat go to the deepest pixel."""

    def __init__(self, step_m: float, clearance_m: float) -> None:
        self.step_m, self.clearance_m = step_m, clearance_m

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        centre = np.array([[obs.intr.cx, obs.intr.cy]], np.float32)
        if candidate_valid(obs.depth_m, centre, self.step_m, self.clearance_m)[0]:
            return centre[0], centre[0]
        p = deepest_pixel(obs.depth_m)
        return p, p


class NextBestView:
    """The paper's baseline, Learn-to-Score-style next-best view with a depth camera, as an
    oracle: every candidate action (fly ``step_m`` toward each pixel of the labeller's
    grid, one row in 2D; yaw by +-``nbv_yaw_deg``; turn by ``nbv_turn_deg``) is rendered
    and scored by the surface voxels it would see for the first time, counted exactly in
    its own copy of the flight's voxel map (built from the same captures); a move that
    would end the flight by collision is never taken. The best is taken, ties to the
    first in that order. An upper bound of what a learned score could choose."""

    def __init__(
        self,
        renderer: Renderer,
        intr: Intrinsics,
        fc: FlightsSection,
        grid: tuple[int, int],
        fov_deg: float,
        level: bool,
    ) -> None:
        self.renderer, self.intr, self.fc = renderer, intr, fc
        self.fov_deg, self.level = fov_deg, level
        self.map = VoxelMap(scene_voxels(renderer.scene, fc.voxel_m), fc.ray_stride)
        self.collider: Collider | None = None
        turns = (math.radians(fc.nbv_yaw_deg), -math.radians(fc.nbv_yaw_deg))
        self.actions = [Command(p, None, 0.0) for p in candidate_pixels(intr, *grid)] + [
            Command(None, None, y) for y in (*turns, math.radians(fc.nbv_turn_deg))
        ]

    def scores(self, pose: Pose) -> np.ndarray:
        """(A,) int64 new surface voxels of each action from ``pose``; -1 where it collides."""
        if self.collider is None:
            raise AssertionError("scores before the first observation")
        out = np.full(len(self.actions), -1, np.int64)
        for i, cmd in enumerate(self.actions):
            nxt = next_pose(pose, cmd, self.intr, self.fc.step_m, self.fov_deg, self.level)
            if cmd.goto_px is not None and self.collider.ends_flight(
                *self.collider.check(pose.t, nxt.t)
            ):
                continue
            depth = self.renderer.render_depth(self.intr, nxt)
            out[i] = self.map.new_surface(depth, self.intr, nxt)
        return out

    def command(self, obs: Observation) -> Command:
        pose = Pose(obs.pose)
        if self.collider is None:  # the flight's start: its enclosures are known now
            self.collider = Collider.for_start(
                self.renderer,
                scene_boxes(self.renderer.scene),
                pose.t,
                self.fc.collision,
                self.fc.collision_margin_m,
            )
        self.map.integrate(obs.depth_m, obs.intr, pose)
        return self.actions[int(np.argmax(self.scores(pose)))]


# -- the registry -----------------------------------------------------------------------
PilotFactory = Callable[[Manifest, Renderer, np.random.Generator, str], Pilot]


def _intr(man: Manifest) -> Intrinsics:
    c = man.camera
    return Intrinsics.from_fov(c.width, c.height, c.fov_deg)


def _teacher(man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str) -> Pilot:
    return PixelPilot(
        Teacher(renderer, LabelConfig.of(man).with_labels(mode=mode), level=mode == "2d")
    )


def _nbv(man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str) -> Pilot:
    grid = man.labels.model_copy(update={"mode": mode}).grid
    return NextBestView(
        renderer, _intr(man), man.flights, grid, man.camera.fov_deg, level=mode == "2d"
    )


def _random(man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str) -> Pilot:
    return PixelPilot(RandomPixels(rng))


def _forward(man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str) -> Pilot:
    return PixelPilot(Forward(man.flights.step_m, man.poses.clearance_m))


POLICIES: dict[str, PilotFactory] = {
    "teacher": _teacher,  # our labeller: paint or geometric per [labels] method
    "nbv": _nbv,  # the paper's baseline (Learn-to-Score-style), an exact voxel oracle
    "random": _random,
    "forward": _forward,
}
"""Built-in policy name -> ``factory(man, renderer, rng, mode) -> Pilot``."""

MODEL_PREFIXES: dict[str, str] = {"model:": "predicted", "model-gt-depth:": "gt"}
"""``model[-gt-depth]:PATH`` -> the depth the model flies on."""


def model_spec(name: str) -> tuple[str, str] | None:
    """(checkpoint path, ``"predicted"`` or ``"gt"``) of a model policy name, else None."""
    for prefix, depth in MODEL_PREFIXES.items():
        if name.startswith(prefix):
            return name[len(prefix) :], depth
    return None


def resolve_policy(name: str, where: str = "--policy") -> str:
    """A policy name checked before any flight starts; a model's path made absolute (a
    worker elsewhere must find it).

    Raises
    ------
    PolicyError
        An unknown name, a checkpoint that does not exist, or a model policy without
        the training extra.
    """
    spec = model_spec(name)
    if spec is None:
        if name not in POLICIES:
            accepted = ", ".join([*POLICIES, *(f"{p}PATH" for p in MODEL_PREFIXES)])
            raise PolicyError(f"{where} {name!r}: unknown policy; accepted: {accepted}")
        return name
    path, depth = spec
    p = Path(path).expanduser()
    if not p.exists():  # a checkpoint file, or a train OUT folder that holds model.pt
        raise PolicyError(f"{where} {name!r}: no checkpoint file or folder {str(p)!r}")
    prefix = next(k for k, v in MODEL_PREFIXES.items() if v == depth)
    resolved = f"{prefix}{p.resolve()}"
    load_model(resolved)  # a bad checkpoint is one line now, not a failure in every flight
    return resolved


def _model_class(name: str) -> Callable[..., Policy]:
    try:
        module = importlib.import_module("datafactory.train.policy")
        cls: Callable[..., Policy] = module.ModelPolicy
    except (ImportError, AttributeError) as exc:
        raise PolicyError(
            f"policy {name!r} needs the model code and torch: pip install "
            f"'datafactory[train]' ({type(exc).__name__}: {exc})"
        ) from None
    return cls


_MODELS: dict[tuple[str, str, int, int], Policy] = {}
"""Models loaded in this process, by (path, depth, size, mtime): loaded once, not per flight
(a GoToNet's inference keeps no state between calls)."""


def load_model(name: str) -> Policy:
    """The :class:`Policy` of a ``model:`` / ``model-gt-depth:`` name, loaded once per process.

    Raises
    ------
    PolicyError
        The training extra is missing, or the checkpoint cannot be loaded.
    """
    spec = model_spec(name)
    assert spec is not None, name
    path, depth = spec
    st = Path(path).stat()
    key = (path, depth, st.st_size, st.st_mtime_ns)
    if key not in _MODELS:
        cls = _model_class(name)
        try:
            _MODELS[key] = cls(path, depth=depth)
        except DatafactoryError:
            raise
        except Exception as exc:  # noqa: BLE001 - any failure to load is the checkpoint's
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
            raise PolicyError(
                f"policy {name!r}: cannot load the model: {type(exc).__name__}: {first}"
            ) from None
    return _MODELS[key]


def make_policy(
    name: str, man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str = "3d"
) -> Pilot:
    """The pilot named ``name`` for one flight in ``renderer``'s scene.

    ``rng`` is the flight's own generator for this policy; ``mode`` is ``"3d"`` or ``"2d"``.
    """
    if model_spec(name) is not None:
        return PixelPilot(load_model(name))
    if name not in POLICIES:
        resolve_policy(name)  # raises the one-line error
    return POLICIES[name](man, renderer, rng, mode)
