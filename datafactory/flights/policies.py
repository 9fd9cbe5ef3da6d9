"""Who flies: the policies of the test flights, behind one seam.

Two small protocols:

- :class:`Policy`, the contract a trained model implements: an :class:`Observation` in,
  a Goto and a Lookat pixel out (each (2,) float32, x right, y down);
- :class:`Pilot`, what a flight calls each step: an observation in, a
  :class:`~datafactory.flights.motion.Command` out. A pixel policy becomes a pilot
  through :class:`PixelPilot`; the next-best-view baseline is a pilot of its own, since
  its rotations in place (25 degrees, 180 degrees) are not pixels.

:data:`POLICIES` maps a name to a factory ``(man, renderer, rng, mode, parts) -> Pilot``: a
new policy is one class plus one line there (``parts``, :class:`FlightParts`: the
implementations a pilot that keeps a map builds it from). :func:`make_policy` also resolves
``model:PATH`` and ``model-gt-depth:PATH`` (a trained GoToNet checkpoint, with predicted
or ground-truth depth) through ``datafactory.train.policy.ModelPolicy``, imported only
then (it needs torch: the ``datafactory[train]`` extra). Policies that draw anything get
their own generator at construction; none reads global state.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.config import derive
from datafactory.config.registry import POLICIES
from datafactory.errors import DatafactoryError
from datafactory.flights.checks import CameraVeto, DepthCheck, Veto, deepest
from datafactory.flights.config import FlightsSection
from datafactory.flights.dynamics import flight_collider, sweep_radius_m
from datafactory.flights.motion import (
    Collider,
    Command,
    next_pose,
)
from datafactory.flights.painted import PaintedSurface
from datafactory.flights.scene import scene_voxels
from datafactory.flights.voxels import VoxelMap
from datafactory.labels import LabelConfig, label_sample
from datafactory.manifest import Manifest
from datafactory.render.base import Renderer, Views
from datafactory.stages.candidates import candidate_pixels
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


class ModelPolicy(Policy, Protocol):
    """A trained model: a :class:`Policy` with a blocked head (``blocked(obs)``: it sees no
    valid move; a model without a trained head never is) and the depth it reads
    (``depth_m(obs)``: (H, W) float32 metres along each ray of ``obs``'s image, predicted
    from the RGB, or the depth camera's for a ``model-gt-depth:`` model)."""

    def blocked(self, obs: Observation) -> bool: ...

    def depth_m(self, obs: Observation) -> F32: ...

    @property
    def has_candidate_head(self) -> bool: ...

    def best_candidate(self, obs: Observation) -> F32: ...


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


class ModelPilot:
    """A trained model as a pilot: its Goto and Lookat pixels, blocked when its blocked
    head fires (then ``[flights] blocked`` turns it in place, as it turns the teacher,
    toward the side its own depth (:meth:`ModelPolicy.depth_m`) puts deeper: a ``model:``
    pilot reads nothing but the RGB).

    With ``check`` (``[flights] model_checks_moves``) the model tests its Goto on the
    depth it reads itself (:meth:`ModelPolicy.depth_m`: for ``model:``, its depth net's
    prediction from the RGB, so the flight stays RGB-only), as ``forward`` tests its
    centre pixel on the depth camera's; with ``safety`` (``[flights] model_safety``) a
    safety layer vetoes the move too (:class:`Veto`: the flight's own collision rule, or
    the body's sweep through the depth camera's image). Where the move fails, the model
    flies to its deepest predicted pixel instead, and is blocked where that fails too."""

    def __init__(
        self,
        policy: ModelPolicy,
        check: DepthCheck | None = None,
        best_candidate: bool = False,
        safety: Veto | None = None,
    ) -> None:
        self.policy, self.check, self.best = policy, check, best_candidate
        self.safety = safety

    def _clear(self, depth_m: F32, px: np.ndarray, obs: Observation, pose: Pose) -> bool:
        if self.check is not None and not self.check.clear(depth_m, px, obs.intr, pose):
            return False
        return self.safety is None or not self.safety.vetoes(obs, pose, px)

    def command(self, obs: Observation) -> Command:
        goto, lookat = self.policy.act(obs)
        if self.best:  # [flights] model_goto = "best_candidate"
            goto = self.policy.best_candidate(obs)
        goto = np.asarray(goto, np.float32)
        cmd = Command(goto, np.asarray(lookat, np.float32), blocked=self.policy.blocked(obs))
        if self.check is None and self.safety is None and not cmd.blocked:
            return cmd
        depth = np.asarray(self.policy.depth_m(obs), np.float32)
        if cmd.blocked:  # the turn picks its side on the depth the model reads
            return replace(cmd, depth_m=depth)
        pose = Pose(obs.pose)
        if self._clear(depth, goto, obs, pose):
            return cmd
        guard = self.check if self.check is not None else self.safety
        assert guard is not None  # neither: returned above
        fb = deepest(depth, obs.intr, guard.level)
        assert fb.goto_px is not None
        ok = self._clear(depth, fb.goto_px, obs, pose)
        return Command(fb.goto_px, fb.lookat_px, blocked=not ok, depth_m=depth)


# -- built-in policies ------------------------------------------------------------------
class MoveCheck:
    """The flight's own collision test of a pilot's candidate move: ``[flights] collision``
    with the start's enclosures left out (built at the first pose a pilot sees, which is
    the flight's start), as :class:`~datafactory.flights.fly.FlightSim` applies it."""

    def __init__(
        self, renderer: Renderer, intr: Intrinsics, fc: FlightsSection, fov_deg: float, level: bool
    ) -> None:
        self.renderer, self.intr, self.fc, self.fov_deg, self.level = (
            renderer,
            intr,
            fc,
            fov_deg,
            level,
        )
        self.collider: Collider | None = None

    def ends_flight(self, pose: Pose, cmd: Command) -> bool:
        if self.collider is None:
            self.collider = flight_collider(self.renderer, self.fc, pose.t)
        nxt = next_pose(pose, cmd, self.intr, self.fc.step_m, self.fov_deg, self.level)
        return self.collider.ends_flight(*self.collider.check(pose.t, nxt.t))

    def vetoes(self, obs: Observation, pose: Pose, px: np.ndarray) -> bool:
        """As a model pilot's safety layer (``model_safety = "collider"``, :class:`Veto`)."""
        return self.ends_flight(pose, Command.pixels(px, px))


class Teacher:
    """The factory's own labels at the current pose (what GoToNet imitates): the labeller
    ``[labels] method`` names, counting what ``[labels] count`` says (unseen pixels, or
    the unseen surface voxels the flights measure), its grid one row in the 2D mode, its
    non-exposing fallback on the centre row there (``[labels] fallback_2d = "centre_row"``, the line the 2D
    labels lie on: the deepest pixel of the whole image is often a ceiling corner, whose
    ray flown horizontally runs into whatever is ahead). Blocked when no candidate move
    of the grid is valid (the dataset's ``blocked``).

    With ``check`` (``[flights] teacher_checks_moves``), a move that would end the flight
    is never commanded: the labels' validity is the depth at each candidate's pixel, but
    the N^2-weighted Goto pixel lies between candidates (its ray may meet a surface
    within a step) and the test rule ends a flight on an object's *bounding box* (the
    space under a table, in front of a shelf), which no depth shows. The teacher then
    takes the label grid's best candidate whose move is safe (most unseen pixels; its
    pixel as Goto, its unseen centroid as Lookat), and is blocked when none is. The
    oracle ``nbv`` tests its moves the same way.
    """

    def __init__(
        self, renderer: Renderer, cfg: LabelConfig, check: MoveCheck | None = None
    ) -> None:
        self.renderer, self.cfg, self.check = renderer, cfg, check

    def command(self, obs: Observation) -> Command:
        lab = label_sample(self.renderer, obs.intr, obs.depth_m, obs.pose, self.cfg)
        cmd = Command(lab.goto, lab.lookat, blocked=lab.blocked)
        if self.check is None or lab.blocked:
            return cmd
        pose = Pose(obs.pose)
        if not self.check.ends_flight(pose, cmd):
            return cmd
        pixels = candidate_pixels(obs.intr, *self.cfg.labels.grid)
        order = np.argsort(-lab.unseen_count.astype(np.int64), kind="stable")
        for k in order:
            if not lab.candidate_valid[k]:
                continue
            c = lab.unseen_centroid[k]
            look = c if np.isfinite(c).all() else pixels[k]
            alt = Command(pixels[k].copy(), np.asarray(look, np.float32).copy())
            if not self.check.ends_flight(pose, alt):
                return alt
        return Command(lab.goto, lab.lookat, blocked=True)


class MapTurns:
    """``teacher-map``: the teacher's labels, and turns in place chosen with a map of the
    flight. Each step its own :class:`NextBestView` (the flight's voxel map, from the
    same captures) scores the oracle's actions; when a turn in place (+-``nbv_yaw_deg``,
    ``nbv_turn_deg``) would show more new surface voxels than every safe move, it turns,
    and otherwise it flies the teacher's command.

    A reference, not a one-image policy: the labels GoToNet imitates do not remember the
    flight, and this pilot does. It tells how much of ``nbv``'s lead over the teacher is
    turns chosen with a memory (BENCHMARKS.md "Flights: the blocked case")."""

    def __init__(self, teacher: Pilot, oracle: NextBestView) -> None:
        if all(a.goto_px is not None for a in oracle.actions):
            raise ValueError("teacher-map needs an oracle that can turn in place")
        self.teacher, self.oracle = teacher, oracle
        self.moves = np.array([a.goto_px is not None for a in oracle.actions])
        self.turns = np.flatnonzero(~self.moves)

    def command(self, obs: Observation) -> Command:
        oracle = self.oracle
        scores = oracle.scores(oracle.observe(obs))
        best_turn = self.turns[int(np.argmax(scores[self.turns]))]
        if scores[best_turn] > max(int(scores[self.moves].max()), 0):
            return oracle.actions[best_turn]
        return self.teacher.command(obs)


class RandomPixels:
    """A uniformly random Goto and Lookat pixel each step."""

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def act(self, obs: Observation) -> tuple[np.ndarray, np.ndarray]:
        size = np.array([obs.intr.width, obs.intr.height], np.float64)
        goto, lookat = self.rng.random((2, 2)) * size - 0.5
        return goto.astype(np.float32), lookat.astype(np.float32)


class Forward:
    """The centre pixel; when that move would collide, Goto and Lookat go to the deepest
    pixel (of the centre row in the 2D mode, where a level flight goes). Blocked when that
    move would collide too (the whole view, or row, is that close).

    A move collides when it fails the labeller's validity rule on the depth camera (the
    depth at its pixel is under ``step_m`` plus the clearance) or, for a body, when
    ``radius_m`` swept along it meets a point the depth shows; with ``check``, also when
    it fails the flight's own collision rule (the swept body against the mesh and the
    objects' boxes, as the teacher and ``nbv`` test theirs): a box's inside, or a surface
    beside the body outside the view, is no depth camera's to see. ``forward`` has the
    check; ``forward-depth`` reads the depth camera alone (a camera-only pilot's
    baseline)."""

    def __init__(
        self,
        step_m: float,
        clearance_m: float,
        level: bool,
        radius_m: float = 0.0,
        check: MoveCheck | None = None,
    ) -> None:
        self.depth = DepthCheck(step_m, clearance_m, level, radius_m)
        self.check = check

    def _clear(self, obs: Observation, px: np.ndarray, pose: Pose) -> bool:
        if not self.depth.clear(obs.depth_m, px, obs.intr, pose):
            return False
        return self.check is None or not self.check.ends_flight(pose, Command.pixels(px, px))

    def command(self, obs: Observation) -> Command:
        pose = Pose(obs.pose)
        centre = np.array([obs.intr.cx, obs.intr.cy], np.float32)
        if self._clear(obs, centre, pose):
            return Command.pixels(centre, centre.copy())
        cmd = deepest(obs.depth_m, obs.intr, self.depth.level)
        assert cmd.goto_px is not None
        return Command(cmd.goto_px, cmd.lookat_px, blocked=not self._clear(obs, cmd.goto_px, pose))


class NextBestView:
    """The paper's baseline, Learn-to-Score-style next-best view with a depth camera, as an
    oracle: every candidate action (fly ``step_m`` toward each pixel of the labeller's
    grid, one row in 2D; yaw by +-``nbv_yaw_deg``; turn by ``nbv_turn_deg``) is rendered
    and scored by the surface voxels it would see for the first time, counted exactly in
    its own copy of the flight's voxel map (built from the same captures); a move that
    would end the flight by collision is never taken. The best is taken, ties to the
    first in that order. An upper bound of what a learned score could choose.

    With ``turns=False`` (the policy ``nbv-moves``) it has only the moves: the oracle in
    the teacher's own action space (a pixel move every step), blocked when no move is
    safe (then ``[flights] blocked`` applies, as to the teacher). It separates what the
    oracle gains from its exact map from what it gains from turning in place."""

    def __init__(
        self,
        renderer: Renderer,
        intr: Intrinsics,
        fc: FlightsSection,
        grid: tuple[int, int],
        fov_deg: float,
        level: bool,
        turns: bool = True,
        voxel_map: type[VoxelMap] = VoxelMap,
    ) -> None:
        self.renderer, self.intr, self.fc = renderer, intr, fc
        self.fov_deg, self.level = fov_deg, level
        self.map = voxel_map(scene_voxels(renderer.scene, fc.voxel_m), fc.ray_stride)
        self.collider: Collider | None = None
        yaws = (math.radians(fc.nbv_yaw_deg), -math.radians(fc.nbv_yaw_deg))
        self.actions = [Command(p, None, 0.0) for p in candidate_pixels(intr, *grid)]
        if turns:
            self.actions += [Command(None, None, y) for y in (*yaws, math.radians(fc.nbv_turn_deg))]

    def scores(self, pose: Pose) -> np.ndarray:
        """(A,) int64 new surface voxels of each action from ``pose``; -1 where it collides.

        The actions' depths are rendered in batches of views that share an orientation
        (the moves share the current one: one :meth:`Renderer.cast_t_shared` call for
        them all, each view the same t as :meth:`Renderer.render_depth`) and counted by
        the map's compiled traversal;
        :func:`datafactory.testing.reference.scores_reference` renders and counts them one
        by one."""
        if self.collider is None:
            raise AssertionError("scores before the first observation")
        out = np.full(len(self.actions), -1, np.int64)
        nxt = [self._next(pose, cmd) for cmd in self.actions]
        ends = self._ends_flight(pose, nxt)
        todo = [i for i in range(len(self.actions)) if not ends[i]]
        groups: dict[bytes, list[int]] = {}
        for i in todo:
            groups.setdefault(nxt[i].R.tobytes(), []).append(i)
        for idx in groups.values():
            views = Views(self.intr, nxt[idx[0]].R, np.stack([nxt[i].t for i in idx]))
            t = self.renderer.cast_t_shared(views)
            depth = np.where(np.isfinite(t), t, np.float32(0.0)).astype(np.float32)
            for g, i in enumerate(idx):
                out[i] = self.map.new_surface(depth[g].reshape(self.intr.shape), self.intr, nxt[i])
        return out

    def _next(self, pose: Pose, cmd: Command) -> Pose:
        return next_pose(pose, cmd, self.intr, self.fc.step_m, self.fov_deg, self.level)

    def _ends_flight(self, pose: Pose, nxt: list[Pose]) -> list[bool]:
        """Per action, whether its move ends the flight: the flight's own rule
        (:meth:`Collider.check_many`, every move in one call, each answered as alone, and
        :meth:`Collider.ends_flight`); a turn in place never does."""
        c = self.collider
        assert c is not None
        moves = [i for i, cmd in enumerate(self.actions) if cmd.goto_px is not None]
        out = [False] * len(self.actions)
        if moves:
            bbox, contact = c.check_many(pose.t, np.stack([nxt[i].t for i in moves]))
            for k, i in enumerate(moves):
                out[i] = c.ends_flight(bool(bbox[k]), bool(contact[k]))
        return out

    def observe(self, obs: Observation) -> Pose:
        """Take in a capture: the collision test at the flight's start (its enclosures are
        known then), the capture into the map. Returns its pose."""
        pose = Pose(obs.pose)
        if self.collider is None:
            self.collider = flight_collider(self.renderer, self.fc, pose.t)
        self.map.integrate(obs.depth_m, obs.intr, pose)
        return pose

    def command(self, obs: Observation) -> Command:
        pose = self.observe(obs)
        scores = self.scores(pose)
        best = int(np.argmax(scores))
        if scores[best] < 0:  # every action is a move and none is safe (``nbv-moves``)
            cmd = deepest(obs.depth_m, obs.intr, self.level)
            return Command(cmd.goto_px, cmd.lookat_px, blocked=True)
        return self.actions[best]


# -- the registry -----------------------------------------------------------------------
@dataclass(frozen=True)
class FlightParts:
    """The implementations a flight builds its state from: its voxel map, its paint metric
    (:mod:`datafactory.flights.painted`) and the oracle of the pilots that keep a map
    (``nbv``, ``nbv-moves``, ``teacher-map``). The shipping ones by default; the flights
    benchmark's ``--reference`` flies :data:`datafactory.testing.reference.REFERENCE_PARTS`
    (the A/B of the same flights)."""

    voxel_map: type[VoxelMap] = VoxelMap
    painted: type[PaintedSurface] = PaintedSurface
    oracle: type[NextBestView] = NextBestView


SHIPPING = FlightParts()
"""The parts every flight is built from but the benchmark's A/B."""

PilotFactory = Callable[[Manifest, Renderer, np.random.Generator, str, FlightParts], Pilot]


def _intr(man: Manifest) -> Intrinsics:
    c = man.camera
    return Intrinsics.from_fov(c.width, c.height, c.fov_deg)


def _teacher(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    cfg = LabelConfig.of(man).with_labels(mode=mode, fallback_2d="centre_row")
    check = None
    if man.flights.teacher_checks_moves:
        check = MoveCheck(renderer, _intr(man), man.flights, man.camera.fov_deg, mode == "2d")
    return Teacher(renderer, cfg, check)


def _oracle(
    man: Manifest, renderer: Renderer, mode: str, turns: bool, parts: FlightParts
) -> NextBestView:
    grid = derive(man.labels, mode=mode).grid
    fov, level = man.camera.fov_deg, mode == "2d"
    return parts.oracle(
        renderer, _intr(man), man.flights, grid, fov, level, turns, voxel_map=parts.voxel_map
    )


def _nbv(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    return _oracle(man, renderer, mode, True, parts)


def _nbv_moves(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    return _oracle(man, renderer, mode, False, parts)


def _teacher_map(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    teacher = _teacher(man, renderer, rng, mode, parts)
    return MapTurns(teacher, _oracle(man, renderer, mode, True, parts))


def _random(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    return PixelPilot(RandomPixels(rng))


def _forward(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    fc = man.flights
    check = MoveCheck(renderer, _intr(man), fc, man.camera.fov_deg, mode == "2d")
    return Forward(fc.step_m, man.poses.clearance_m, mode == "2d", sweep_radius_m(fc), check)


def _forward_depth(
    man: Manifest, renderer: Renderer, rng: np.random.Generator, mode: str, parts: FlightParts
) -> Pilot:
    fc = man.flights
    return Forward(fc.step_m, man.poses.clearance_m, mode == "2d", sweep_radius_m(fc))


# POLICIES (datafactory.config.registry): built-in policy name -> one of the factories above.

MODEL_PREFIXES: dict[str, str] = {"model:": "predicted", "model-gt-depth:": "gt"}
"""``model[-gt-depth]:PATH`` -> the depth the model flies on."""


def model_spec(name: str) -> tuple[str, str] | None:
    """(checkpoint path, ``"predicted"`` or ``"gt"``) of a model policy name, else None."""
    for prefix, depth in MODEL_PREFIXES.items():
        if name.startswith(prefix):
            return name[len(prefix) :], depth
    return None


SHIPPED_MODELS = Path(__file__).resolve().parents[2] / "models"
"""The repository's ``models/`` folder: ``model:NAME`` flies ``models/NAME.safetensors``."""
MODEL_SUFFIX = ".safetensors"


def shipped_models(folder: Path | None = None) -> list[str]:
    """The names of the models shipped in ``folder`` (default :data:`SHIPPED_MODELS`:
    ``NAME.safetensors``), sorted."""
    folder = SHIPPED_MODELS if folder is None else folder
    return sorted(p.stem for p in folder.glob(f"*{MODEL_SUFFIX}")) if folder.is_dir() else []


def model_path(path: str, where: str, name: str, folder: Path | None = None) -> Path:
    """The file or folder a model policy's PATH names: a path that exists, else a bare
    name (no folder, no suffix) of a shipped model, ``folder/NAME.safetensors`` (default
    :data:`SHIPPED_MODELS`)."""
    folder = SHIPPED_MODELS if folder is None else folder
    p = Path(path).expanduser()
    if p.exists() or Path(path).name != path or Path(path).suffix:
        return p
    shipped = folder / f"{path}{MODEL_SUFFIX}"
    if shipped.is_file():
        return shipped
    names = shipped_models(folder)
    raise PolicyError(
        f"{where} {name!r}: no checkpoint file or folder {str(p)!r}, and no shipped model "
        f"{path!r} ({shipped}); shipped: {', '.join(names) if names else 'none yet'}"
    )


def resolve_policy(name: str, where: str = "--policy") -> str:
    """A policy name checked before any flight starts; a model's path made absolute (a
    worker elsewhere must find it), a shipped model's name made its file's path
    (:func:`model_path`).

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
    p = model_path(path, where, name)
    if not p.exists():  # a checkpoint file, or a train OUT folder that holds model.pt
        raise PolicyError(f"{where} {name!r}: no checkpoint file or folder {str(p)!r}")
    prefix = next(k for k, v in MODEL_PREFIXES.items() if v == depth)
    resolved = f"{prefix}{p.resolve()}"
    load_model(resolved)  # a bad checkpoint is one line now, not a failure in every flight
    return resolved


def _model_class(name: str) -> Callable[..., ModelPolicy]:
    try:
        module = importlib.import_module("datafactory.train.policy")
        cls: Callable[..., ModelPolicy] = module.ModelPolicy
    except (ImportError, AttributeError) as exc:
        raise PolicyError(
            f"policy {name!r} needs the model code and torch: pip install "
            f"'datafactory[train]' ({type(exc).__name__}: {exc})"
        ) from None
    return cls


_MODELS: dict[tuple[str, str, int, int], ModelPolicy] = {}
"""Models loaded in this process, by (path, depth, size, mtime): loaded once, not per flight
(a GoToNet's inference keeps no state between calls)."""


def load_model(name: str) -> ModelPolicy:
    """The :class:`ModelPolicy` of a ``model:`` / ``model-gt-depth:`` name, loaded once per process.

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


def _model_safety(man: Manifest, renderer: Renderer, mode: str) -> Veto | None:
    """A model pilot's safety layer, ``[flights] model_safety``."""
    fc, level = man.flights, mode == "2d"
    if fc.model_safety == "collider":
        return MoveCheck(renderer, _intr(man), fc, man.camera.fov_deg, level)
    if fc.model_safety == "depth-camera":
        return CameraVeto(DepthCheck(fc.step_m, man.poses.clearance_m, level, sweep_radius_m(fc)))
    return None


def make_policy(
    name: str,
    man: Manifest,
    renderer: Renderer,
    rng: np.random.Generator,
    mode: str = "3d",
    parts: FlightParts = SHIPPING,
) -> Pilot:
    """The pilot named ``name`` for one flight in ``renderer``'s scene.

    ``rng`` is the flight's own generator for this policy; ``mode`` is ``"3d"`` or ``"2d"``;
    ``parts`` : what a pilot that keeps a map builds it from (:class:`FlightParts`).
    """
    if model_spec(name) is not None:
        check = None
        if man.flights.model_checks_moves:
            fc = man.flights
            clearance = man.poses.clearance_m + fc.model_check_margin_m
            radius = max(fc.model_check_radius_m, sweep_radius_m(fc))  # at least the body's
            check = DepthCheck(fc.step_m, clearance, mode == "2d", radius)
        model = load_model(name)
        best = man.flights.model_goto == "best_candidate"
        if best and not model.has_candidate_head:
            raise PolicyError(
                f'policy {name!r}: [flights] model_goto = "best_candidate" needs a model '
                "trained with [train] candidate_weight > 0; this one has no candidate head"
            )
        return ModelPilot(model, check, best, _model_safety(man, renderer, mode))
    if name not in POLICIES:
        resolve_policy(name)  # raises the one-line error
    return POLICIES[name](man, renderer, rng, mode, parts)
