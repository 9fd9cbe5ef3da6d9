"""The run manifest: a TOML file validated by a strict pydantic schema.

Every constant of the GoToNet paper is a setting here, with the paper's value
as its default. Unknown keys are refused (a typo must never be silently
ignored, as Kubric's flags are).
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, ValidationError, model_validator
from pydantic_core import ErrorDetails

from datafactory.config import derive
from datafactory.config.flights import FlightsSection
from datafactory.config.registry import BACKENDS, LABELLERS
from datafactory.config.train import TrainSection
from datafactory.errors import ManifestError

# Strict scalars: a TOML string, boolean or float is never coerced into an int (or a
# string into a float or a boolean); an int is accepted where a float is asked for.
# Every float must be finite (allow_inf_nan=False) and every count and size has an
# upper bound that the error message states.
Int = Annotated[int, Strict()]
Float = Annotated[float, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]


Fraction = Annotated[float, Strict(), Field(ge=0, le=1)]

if TYPE_CHECKING:
    BackendName = str
    LabellerName = str
else:  # the registries' names, not restated
    BackendName = BACKENDS.literal()
    LabellerName = LABELLERS.literal()
MAX_SEED = 2**63 - 1


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, allow_inf_nan=False)


class RunSection(_Strict):
    name: Annotated[
        str, Strict(), Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9._-]+$")
    ] = "run"
    seed: Annotated[int, Strict(), Field(ge=0, le=MAX_SEED)] = 0
    shards: Annotated[int, Strict(), Field(ge=1, le=1_000_000)] = 1
    samples_per_shard: Annotated[int, Strict(), Field(ge=1, le=100_000)] = 16
    total_samples: Annotated[int, Strict(), Field(ge=1, le=100_000_000)] | None = None
    """When set, the run makes exactly this many samples: ``shards`` becomes
    ceil(total / samples_per_shard) and the last shard holds the remainder."""

    @model_validator(mode="after")
    def _total(self) -> RunSection:
        if self.total_samples is not None:
            n = -(-self.total_samples // self.samples_per_shard)
            object.__setattr__(self, "shards", n)
        return self

    def samples_in_shard(self, shard_id: int) -> int:
        if self.total_samples is None or shard_id < self.shards - 1:
            return self.samples_per_shard
        return self.total_samples - self.samples_per_shard * (self.shards - 1)

    @property
    def samples(self) -> int:
        return (
            self.total_samples
            if self.total_samples is not None
            else self.shards * self.samples_per_shard
        )


class ProceduralConfig(_Strict):
    """``[scenes.procedural]``: floor plan parameters of the procedural scenes
    (:func:`datafactory.scenes.procedural.generate_scene`); lengths in metres, ranges as
    (min, max)."""

    rooms_x: Annotated[int, Strict(), Field(ge=1, le=32)] = 3
    rooms_y: Annotated[int, Strict(), Field(ge=1, le=32)] = 2
    room_size_m: tuple[
        Annotated[float, Strict(), Field(gt=0, le=100.0)],
        Annotated[float, Strict(), Field(gt=0, le=100.0)],
    ] = (3.5, 6.0)
    corridor_width_m: Annotated[float, Strict(), Field(gt=0, le=20.0)] = 1.6
    corridor_probability: Fraction = 0.5
    height_m: tuple[
        Annotated[float, Strict(), Field(gt=0, le=50.0)],
        Annotated[float, Strict(), Field(gt=0, le=50.0)],
    ] = (2.6, 3.4)
    wall_thickness_m: Annotated[float, Strict(), Field(gt=0, le=5.0)] = 0.12
    door_width_m: Annotated[float, Strict(), Field(gt=0, le=20.0)] = 1.0
    door_height_m: Annotated[float, Strict(), Field(gt=0, le=50.0)] = 2.1
    furniture_per_room: tuple[
        Annotated[int, Strict(), Field(ge=0, le=100)], Annotated[int, Strict(), Field(ge=0, le=100)]
    ] = (3, 7)
    clutter_per_room: tuple[
        Annotated[int, Strict(), Field(ge=0, le=200)], Annotated[int, Strict(), Field(ge=0, le=200)]
    ] = (2, 6)

    # -- added after the first release: opt-in, at their defaults the scenes are the
    # first release's byte for byte (and the manifest hash omits them)
    storeys: tuple[
        Annotated[int, Strict(), Field(ge=1, le=8)], Annotated[int, Strict(), Field(ge=1, le=8)]
    ] = (1, 1)
    """Storeys per building, drawn per scene: the floor plan repeated, each storey with its
    own materials and furniture, joined by a U-shaped stair (two flights and a landing)
    under an opening in the slab above."""
    stair_width_m: Annotated[float, Strict(), Field(ge=0.5, le=3.0)] = 0.8
    """Width of one stair flight (a stair is two flights side by side)."""
    atrium_probability: Fraction = 0.0
    """Chance that a room (not a stair room) is double height: no slab between it and the
    room above, which is left empty (a gallery of the upper storey's doors over it)."""
    furniture_set: Literal["basic", "home"] = "basic"
    """``basic``: boxes, tables, shelves, columns, cylinders. ``home`` adds chairs, sofas,
    beds, lamps and plants (each a seeded composite of primitives) and fills shelves."""
    photo_texture_probability: Fraction = 0.0
    """Chance that a wall, floor or ceiling material is a photograph from
    ``skimage.data`` (brick, gravel, grass) tinted by the material's two colours and
    scaled in metres, instead of a procedural pattern; still far from the paint red."""

    @model_validator(mode="after")
    def _consistent(self) -> ProceduralConfig:
        for key in (
            "room_size_m",
            "height_m",
            "furniture_per_room",
            "clutter_per_room",
            "storeys",
        ):
            lo, hi = getattr(self, key)
            if lo > hi:
                raise ValueError(f"{key} = [{lo}, {hi}]: the minimum must not exceed the maximum")
        need = self.door_width_m + 2 * self.wall_thickness_m + 0.6
        if self.room_size_m[0] < need:
            raise ValueError(
                f"room_size_m minimum {self.room_size_m[0]} is too small for door_width_m = "
                f"{self.door_width_m} and wall_thickness_m = {self.wall_thickness_m}: "
                f"need at least {need:g}"
            )
        if self.storeys[1] > 1:
            # a U-shaped stair of 19 cm risers and goings of at least 16 cm, two flights
            # wide, must fit the smallest room at the tallest storey (scenes/procedural.py)
            steps = math.ceil((self.height_m[1] + 0.1) / 2 / 0.19)
            inner = self.wall_thickness_m + 0.04
            across = 2 * self.stair_width_m + 0.05 + inner
            along = steps * 0.16 + self.stair_width_m + 0.05 + inner
            need = max(across, along)
            if self.room_size_m[0] < need:
                raise ValueError(
                    f"room_size_m minimum {self.room_size_m[0]} is too small for a stair "
                    f"(stair_width_m = {self.stair_width_m}, height_m up to {self.height_m[1]}): "
                    f"need at least {need:.2f}"
                )
        if self.corridor_width_m <= self.wall_thickness_m:
            raise ValueError(
                f"corridor_width_m = {self.corridor_width_m} must exceed wall_thickness_m = "
                f"{self.wall_thickness_m}"
            )
        return self


class ScenesSection(_Strict):
    count: Annotated[int, Strict(), Field(ge=1, le=100_000)] = 4
    """Procedural scenes to generate (ignored when ``files`` is given)."""
    files: Annotated[list[Str], Field(max_length=100_000)] = Field(default_factory=list)
    """Mesh files (OBJ, GLB, GLTF, PLY, STL, OFF), globs (``"scans/*/mesh.ply"``, ``**``
    allowed) or directories (every mesh file under them), relative to the manifest; the
    scene set is every file named, in this order, each glob's and directory's sorted."""
    allow_outside_paths: Bool = False
    """``files`` may name files outside the manifest's folder and the working directory."""
    up_axis: Literal["auto", "z", "y"] = "auto"
    """``auto``: glTF (.glb, .gltf) is y-up by its specification, any other file z-up."""
    scale: Annotated[float, Strict(), Field(gt=0, le=1000.0)] = 1.0
    appearance: Literal["texture", "face"] = "texture"
    """Imported scenes: ``texture`` keeps image textures (per pixel), vertex colours
    (interpolated) and material colours; ``face`` is the first release's importer, one
    colour per face (textures averaged)."""
    max_triangles: Annotated[int, Strict(), Field(ge=1, le=100_000_000)] = 5_000_000
    """An imported file with more triangles is refused before it is processed (a worker
    needs about 240 MiB per million triangles while it builds the BVH; BENCHMARKS.md)."""
    draw: Literal["cycle", "random"] = "cycle"
    """Which scene a shard uses: ``cycle``, shard i takes scene i mod n; ``random``, a
    uniform draw per shard from (run seed, shard), the same on every machine."""
    procedural: ProceduralConfig = Field(default_factory=ProceduralConfig)

    @property
    def n_scenes(self) -> int:
        """How many scenes the run has: one per file, else ``count`` procedural ones."""
        return len(self.files) if self.files else self.count


class CameraNoise(_Strict):
    """``[camera.noise]``: a sensor like a drone's (:mod:`datafactory.render.sensor`, whose
    docstring gives the formulas and their sources). Every model is off by default: the
    observation is then the renderer's exact depth and RGB, byte for byte, and the table
    stays out of the manifest hash. The factory's labels always read the exact depth; a
    dataset stores the noisy observation."""

    depth: Bool = False
    """Depth noise and dropout: axial noise of std ``sigma(z) = depth_sigma0_m +
    depth_sigma_k_per_m * (z - depth_z0_m)^2`` (z: depth along the optical axis, metres),
    and no return (depth 0) on the far side of a depth discontinuity and at grazing
    incidence. The defaults are Nguyen, Izadi and Lovell's (2012) Kinect model."""
    depth_sigma0_m: Annotated[float, Strict(), Field(ge=0, le=1.0)] = 0.0012
    depth_sigma_k_per_m: Annotated[float, Strict(), Field(ge=0, le=1.0)] = 0.0019
    depth_z0_m: Annotated[float, Strict(), Field(ge=0, le=100.0)] = 0.4
    edge_jump_rel: Annotated[float, Strict(), Field(gt=0, le=10.0)] = 0.05
    """A pixel lies on the far side of a discontinuity (the shadow of a structured-light
    projector, the band a stereo pair cannot match) when a 4-neighbour is nearer than the
    surface through the pixel predicts by more than this fraction, in inverse depth
    (:func:`datafactory.render.sensor.far_side_of_edge`)."""
    edge_dropout: Fraction = 1.0
    """The chance that such a pixel returns nothing."""
    grazing_start_deg: Annotated[float, Strict(), Field(ge=0, le=90.0)] = 70.0
    """The chance of no return grows linearly from 0 at this angle between the ray and the
    surface normal to 1 at 90 degrees (90 = no grazing dropout)."""
    rgb: Bool = False
    """RGB sensor noise, in linear light: shot noise (Poisson in electrons) plus Gaussian
    read noise, then the sRGB encoding and 8-bit rounding (the EMVA 1288 model)."""
    rgb_full_well_e: Annotated[float, Strict(), Field(ge=1, le=1e6)] = 1000.0
    """Electrons a white pixel (linear 1.0) collects in one exposure."""
    rgb_read_noise_e: Annotated[float, Strict(), Field(ge=0, le=1e4)] = 5.0
    """Standard deviation of the read noise, electrons."""
    exposure_s: Annotated[float, Strict(), Field(ge=0, le=1.0)] = 0.0
    """Motion blur: the RGB image integrates the scene over this exposure, centred on the
    capture pose, while the body moves at its velocity and yaw rate (``[flights] dynamics =
    "pybullet"``; a kinematic flight and the factory's captures do not move, so they are
    not blurred). 0 = no blur."""

    @property
    def on(self) -> bool:
        """Whether any model is on (otherwise the observation is the exact render)."""
        return self.depth or self.rgb or self.exposure_s > 0

    def hashed(self) -> dict | None:
        """The settings that change data (those of the models that are on), as resolved
        JSON; None when every model is off."""
        if not self.on:
            return None
        data = self.model_dump(mode="json")
        keep = {"depth": self.depth, "rgb": self.rgb, "exposure_s": self.exposure_s > 0}
        for key in list(data):
            model = next((m for m in ("depth", "rgb") if key.startswith(m + "_")), None)
            if key in ("edge_jump_rel", "edge_dropout", "grazing_start_deg"):
                model = "depth"
            if model is not None and not keep[model]:
                data.pop(key)
        return data


class CameraSection(_Strict):
    width: Annotated[int, Strict(), Field(ge=2, le=4096)] = 224
    height: Annotated[int, Strict(), Field(ge=2, le=4096)] = 224
    fov_deg: Annotated[float, Strict(), Field(ge=1, le=170)] = 90.0
    noise: CameraNoise = Field(default_factory=CameraNoise)
    """``[camera.noise]``: depth and RGB sensor noise and motion blur (off by default)."""


class PosesSection(_Strict):
    clearance_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.3
    pitch_deg: tuple[Float, Float] = (-15.0, 15.0)
    roll_deg: tuple[Float, Float] = (-5.0, 5.0)
    max_attempts: Annotated[int, Strict(), Field(ge=1, le=10_000_000)] = 20000
    """Rejected draws allowed per shard before the scene is declared unusable."""
    body_radius_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.0
    """A pose is also at least this far from every surface: a sphere body of this radius
    around it is free (:func:`datafactory.stages.poses.body_clear`, the check a pybullet
    flight's start passes with ``[flights] drone_radius_m``). 0 = a point camera; a value up
    to ``clearance_m`` changes no pose."""
    file: Str | None = None
    """A poses file (:mod:`datafactory.posefile`, relative to the manifest; written by
    ``datafactory poses`` from flights): every shard takes its poses from it instead of
    drawing them, and no clearance, pitch or roll bound applies. Its scenes must be this
    manifest's (``[run] seed`` and ``[scenes]``)."""
    file_sha256: Str | None = None
    """The sha256 of ``file``: filled in when the manifest is read (a value written here must
    match, so a manifest can pin the file it was made from). It enters the hash, so a
    changed file is a different dataset."""

    @property
    def free_m(self) -> float:
        """The distance (metres) a pose keeps from every surface: the clearance, or the
        body's radius when that is larger."""
        return max(self.clearance_m, self.body_radius_m)

    def with_body(self, radius_m: float) -> PosesSection:
        """These settings for a body of ``radius_m`` (the larger of it and
        ``body_radius_m``); ``self`` when that changes nothing."""
        if radius_m <= self.body_radius_m:
            return self
        return derive(self, body_radius_m=float(radius_m))

    @model_validator(mode="after")
    def _bounds(self) -> PosesSection:
        for key in ("pitch_deg", "roll_deg"):
            lo, hi = getattr(self, key)
            if not (-90 < lo <= hi < 90):
                raise ValueError(f"{key} = [{lo}, {hi}]: need -90 < min <= max < 90")
        return self


class LabelsSection(_Strict):
    MEANING: ClassVar[tuple[str, ...]] = (
        "enabled",
        "mode",
        "method",
        "count",
        "count_voxel_m",
        "kx",
        "ky",
        "step_m",
        "non_exposing_fraction",
        "fallback_2d",
        "move_rule",
    )
    """The settings that change what a Goto or Lookat label means (what is counted, over
    which moves, with which fallback); the others tune how paint approximates the same
    labels. Runs whose labels differ in one of them teach different answers."""

    enabled: Bool = True
    mode: Literal["3d", "2d"] = "3d"
    """``2d``: one row of ``kx`` candidates on the horizontal line through the centre."""
    method: LabellerName = "paint"
    """A key of :data:`datafactory.config.registry.LABELLERS` (the choices are its names)."""
    geometric_stride: Literal[1, 2, 4, 8, 16] = 4
    """``method = "geometric"`` only. 1: every candidate pixel is ray cast (exact). s > 1:
    adaptive sampling: every s-th pixel is cast; a cell between four cast pixels takes
    their state when all four hit the same plane with the same seen state, and is split
    in four otherwise, down to single pixels (``labels/adaptive.py``; BENCHMARKS.md
    gives the measured error against s = 1 and the speed)."""
    kx: Annotated[int, Strict(), Field(ge=1, le=32)] = 3
    ky: Annotated[int, Strict(), Field(ge=1, le=32)] = 3
    step_m: Annotated[float, Strict(), Field(gt=0, le=100.0)] = 1.0
    cull_top_fraction: Annotated[float, Strict(), Field(ge=0, lt=1)] = 0.04
    delta_e_threshold: Annotated[float, Strict(), Field(gt=0, le=400.0)] = 65.0
    """CIE76 ΔE above which a pixel is not paint; ΔE in CIELAB never exceeds ~375."""
    non_exposing_fraction: Fraction = 0.015
    splat_radius_px: Annotated[float, Strict(), Field(gt=0, le=100.0)] = 0.75
    """Half-size of a painted point's splat, in capture-image pixels at its depth."""
    splat_orientation: Literal["surface", "ray"] = "surface"
    """``surface``: splats lie on the local surface plane (estimated from the depth);
    ``ray``: splats face the capture ray (they stand off slanted surfaces)."""
    paint_tolerance_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.02
    paint_tolerance_rel: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.01
    store_candidate_rgb: Bool = False
    move_rule: Literal["depth", "bbox"] = "depth"
    """When a candidate's move is valid. ``depth`` (the paper's dataset, and the first
    release's): the capture's depth at its pixel exceeds ``step_m`` + ``[poses]
    clearance_m``. ``bbox``: that, and its move crosses no object's bounding box (the
    test flights' rule, ``[flights] collision = "bbox"``: the space under a table, in front
    of a shelf, which no depth shows; the boxes holding the capture are enclosures, left
    out); a Goto or fallback pixel whose own move crosses one is replaced by the most
    exposing valid candidate, as the flights' teacher does (``teacher_checks_moves``).
    Data that teaches a model what the flights judge it by; in the manifest hash only
    when ``bbox``."""
    fallback_2d: Literal["centre_row", "image"] = "centre_row"
    """``mode = "2d"`` only: where the non-exposing fallback (the deepest pixel) is looked
    for. ``centre_row``: on the centre row, the line the 2D labels lie on (the paper's
    1 x k reading; a level flight toward it stays level); ``image``: anywhere in the image
    (often a ceiling corner; the first release's 2D data). In the manifest hash only for
    2D labels away from ``"image"``."""

    count: Literal["pixels", "voxels"] = "pixels"
    """What a candidate's N (its unseen count) counts. ``pixels`` (the paper's, and the
    first release's): its unseen pixels. ``voxels``: the distinct cells of a world grid of
    ``count_voxel_m`` that its unseen pixels' surface points fall in, the surface a move
    exposes as the flights measure exposure (surface voxels seen): a near wall fills many
    pixels but few voxels, a far room few pixels but many voxels. The unseen set is the
    same; the centroid (the Lookat's input) is then the mean over voxels. The
    non-exposing test still reads the unseen *pixels* over H W (the paper's test; in
    voxels it would depend on the resolution), which a shard then stores as
    ``unseen_pixels``. One image either way: nothing is
    remembered between captures (``labels/voxelcount.py``; BENCHMARKS.md "Flights: the
    blocked case" measures it in flight). In the manifest hash only when ``voxels``."""
    count_voxel_m: Annotated[float, Strict(), Field(ge=0.01, le=10.0)] = 0.2
    """``count = "voxels"`` only: the grid's cell, metres (the flights' ``voxel_m``
    default). Cells are centred on multiples of it, so a wall on a multiple of it lies
    inside one layer of cells, not on a boundary that float error splits."""

    @property
    def grid(self) -> tuple[int, int]:
        """(kx, ky) actually used: the 2D mode forces one row."""
        return (self.kx, 1) if self.mode == "2d" else (self.kx, self.ky)

    @property
    def counted(self) -> str:
        """What N counts, in words: ``"pixels"`` or ``"surface voxels"``."""
        return "surface voxels" if self.count == "voxels" else "pixels"

    @classmethod
    def meaning_of(cls, labels: Mapping[str, Any]) -> dict[str, Any]:
        """:attr:`MEANING` of a resolved ``[labels]`` (a run index's manifest's), in that
        order; a missing key (a run made before the setting) at the default it was made
        with; ``count_voxel_m`` only when voxels are counted."""
        base = cls().model_dump(mode="json")
        got = {k: labels.get(k, base[k]) for k in cls.MEANING}
        if got["count"] != "voxels":
            got.pop("count_voxel_m")
        return got

    def fallback_row(self, height: int) -> float | None:
        """The row (y, pixels) of the non-exposing fallback in an image ``height`` tall:
        the centre row ``(H - 1) / 2`` (the 2D candidates' row) for 2D labels with
        ``fallback_2d = "centre_row"``, else None (the whole image)."""
        if self.mode == "2d" and self.fallback_2d == "centre_row":
            return 0.5 * height - 0.5
        return None


class AuditSection(_Strict):
    density_samples: Annotated[int, Strict(), Field(ge=0, le=10_000_000)] = 16
    """Samples per run for the dense (9x9) versus sparse (3x3) audit; the paper used 1183."""
    dense_k: Annotated[int, Strict(), Field(ge=1, le=32)] = 9
    visibility_tolerance_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.03
    visibility_tolerance_rel: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.01


class RenderSection(_Strict):
    backend: BackendName = "raster"
    """A key of :data:`datafactory.config.registry.BACKENDS` (the choices are its names): ``raster`` (numba z-buffer views, other
    queries by the ray caster; the default, chosen by ``datafactory bench``) or ``raycast``
    (open3d / Embree for everything: the exact reference, and the first release's bytes)."""
    threads: Annotated[int, Strict(), Field(ge=0, le=1024)] = 0
    """Ray-cast threads per worker; 0 = one per core in-process, 1 inside a cluster."""


HASH_EXCLUDED_SECTIONS: tuple[str, ...] = ("train", "flights")
"""Sections that configure work done *with* a finished dataset (not the dataset itself):
never part of the manifest hash, so changing them never invalidates shards."""

ADDED_AFTER_FIRST_RELEASE: tuple[tuple[str, str], ...] = (
    ("render", "backend"),
    ("scenes", "allow_outside_paths"),
    ("scenes", "max_triangles"),
    ("scenes", "draw"),
    ("poses", "body_radius_m"),
    ("scenes.procedural", "storeys"),
    ("scenes.procedural", "stair_width_m"),
    ("scenes.procedural", "atrium_probability"),
    ("scenes.procedural", "furniture_set"),
    ("scenes.procedural", "photo_texture_probability"),
    ("labels", "move_rule"),
    ("labels", "count"),
    ("labels", "count_voxel_m"),
    ("poses", "file"),
    ("poses", "file_sha256"),
    ("camera", "noise"),
)
"""Settings added after the first release: they enter the manifest hash only when set
away from the value that makes the first release's data (:data:`HASH_OMITTED_AT_DEFAULT`),
so an OUT made by an earlier version from the same settings keeps its hash and resumes. A
section may be a dotted path to a nested table (``scenes.procedural``)."""

FIRST_RELEASE_NOT_DEFAULT: dict[tuple[str, str], object] = {("render", "backend"): "raycast"}
"""The one added setting whose default is not the first release's data: ``[render] backend``
defaults to ``"raster"`` since it was added, so it enters the hash unless set to
``"raycast"`` (an OUT of the first release resumes with ``backend = "raycast"``)."""

IMPORT_FIRST_RELEASE: dict[str, object] = {"up_axis": "z", "appearance": "face"}
"""``[scenes]`` settings of imported scenes whose default changed (``up_axis = "auto"``,
``appearance = "texture"``), with the value that makes the first release's scenes. Without
``files`` (procedural scenes) neither changes any data, so the hash sees them at that value
(procedural manifests keep their hash); with ``files``, ``appearance`` enters the hash
unless it is ``"face"``, so an OUT of imported scenes made by an earlier version is never
resumed with data of the new importer (``--force`` remakes it)."""


class Manifest(_Strict):
    run: RunSection = Field(default_factory=RunSection)
    scenes: ScenesSection = Field(default_factory=ScenesSection)
    camera: CameraSection = Field(default_factory=CameraSection)
    poses: PosesSection = Field(default_factory=PosesSection)
    labels: LabelsSection = Field(default_factory=LabelsSection)
    audit: AuditSection = Field(default_factory=AuditSection)
    render: RenderSection = Field(default_factory=RenderSection)
    flights: FlightsSection = Field(default_factory=FlightsSection)
    train: TrainSection = Field(default_factory=TrainSection)

    def resolved(self) -> dict:
        return self.model_dump(mode="json")

    def hash(self) -> str:
        """sha256 of the canonical JSON of the resolved manifest (file paths as written),
        without the :data:`HASH_OMITTED_AT_DEFAULT` settings that are at their default."""
        data = self.resolved()
        for section in HASH_EXCLUDED_SECTIONS:
            data.pop(section, None)
        for (section, key), default in HASH_OMITTED_AT_DEFAULT.items():
            table = _table(data, section)
            if table.get(key, default) == default:
                table.pop(key, None)
        camera = data["camera"]
        if "noise" in camera:  # only the settings of the models that are on
            noise = self.camera.noise.hashed()
            if noise is None:
                camera.pop("noise")
            else:
                camera["noise"] = noise
        labels = data["labels"]
        if labels.get("mode") != "2d" or labels.get("fallback_2d") == "image":
            labels.pop("fallback_2d", None)  # no effect in 3D; "image" is the first release's
        if labels.get("count", "pixels") == "pixels":
            labels.pop("count_voxel_m", None)  # no effect when counting pixels
        scenes = data["scenes"]
        if not scenes.get("files"):
            if scenes.get("up_axis") == "auto":
                scenes["up_axis"] = IMPORT_FIRST_RELEASE["up_axis"]
            scenes.pop("appearance", None)
        elif scenes.get("appearance") == IMPORT_FIRST_RELEASE["appearance"]:
            scenes.pop("appearance")
        blob = json.dumps(data, sort_keys=True, separators=(",", ":")).encode()
        return hashlib.sha256(blob).hexdigest()


def _table(data: dict, section: str) -> dict:
    """The table ``section`` (a dotted path: ``scenes.procedural``) of a resolved manifest."""
    for part in section.split("."):
        data = data[part]
    return data


def _hash_omitted() -> dict[tuple[str, str], object]:
    defaults = Manifest().resolved()  # the models' own defaults, as resolved JSON
    return {
        (section, key): FIRST_RELEASE_NOT_DEFAULT.get(
            (section, key), _table(defaults, section)[key]
        )
        for section, key in ADDED_AFTER_FIRST_RELEASE
    }


HASH_OMITTED_AT_DEFAULT: dict[tuple[str, str], object] = _hash_omitted()
"""(section, key) of :data:`ADDED_AFTER_FIRST_RELEASE` -> the value at which it stays out
of the hash: the model's default, or :data:`FIRST_RELEASE_NOT_DEFAULT`'s; values compared
as resolved JSON (a tuple is a list)."""


def _loc(loc: tuple) -> str:
    parts = [str(p) for p in loc if not (isinstance(p, str) and p.startswith("function-"))]
    if not parts:
        return "(top level)"
    head, rest = parts[0], parts[1:]
    if not rest:
        return head
    key = ".".join(p if not p.isdigit() else f"[{p}]" for p in rest).replace(".[", "[")
    return f"[{head}].{key}"


def _model_at(loc: tuple) -> type[BaseModel] | None:
    """The section model at ``loc`` (``()`` is the whole manifest), or None past one."""
    model: type[BaseModel] = Manifest
    for part in loc:
        field = model.model_fields.get(str(part))
        ann = field.annotation if field is not None else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model = ann
    return model


def _allowed_keys(loc: tuple) -> list[str]:
    model: type[BaseModel] = Manifest
    for part in loc:
        field = model.model_fields.get(str(part))
        ann = field.annotation if field is not None else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            break
        model = ann
    return sorted(model.model_fields)


def _sections(model: type[BaseModel] = Manifest, at: tuple[str, ...] = ()):
    """Every table of the manifest with its model: ``(("scenes", "procedural"), model)``."""
    yield at, model
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from _sections(ann, (*at, name))


def _unknown(loc: tuple, value: object) -> str:
    """An unknown key or table, with the nearest accepted name (difflib) or the table the
    key belongs to."""
    import difflib

    *table, name = (str(p) for p in loc)
    allowed = _allowed_keys(tuple(table))
    is_table = isinstance(value, dict)
    what = "unknown section" if not table else ("unknown table" if is_table else "unknown key")
    where = f"[{'.'.join((*table, name))}]" if is_table or not table else _loc(loc)
    near = difflib.get_close_matches(name, allowed, n=1, cutoff=0.6)
    if near:
        hint = f"[{'.'.join((*table, near[0]))}]" if is_table or not table else near[0]
        return f"{where}: {what}; did you mean {hint}?"
    homes = [f"[{'.'.join(t)}]" for t, m in _sections() if t and name in m.model_fields]
    if homes and not is_table:
        return f"{where}: {what}; {name} belongs in {' or '.join(homes)}"
    return f"{where}: {what}; accepted {'sections' if not table else 'keys here'}: " + ", ".join(
        allowed
    )


def _is_pair(loc: tuple) -> bool:
    """Whether the setting at ``loc`` is a (min, max) pair (a two-element tuple)."""
    import typing

    model = _model_at(tuple(loc[:-1]))
    field = model.model_fields.get(str(loc[-1])) if model is not None and loc else None
    ann = field.annotation if field is not None else None
    return typing.get_origin(ann) is tuple and len(typing.get_args(ann)) == 2


def _describe(err: ErrorDetails) -> str:
    loc = _loc(err["loc"])
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        return _unknown(_plain(err["loc"]), err.get("input"))
    if err["type"] == "value_error":
        return f"{loc}: {msg.removeprefix('Value error, ')}"
    val = err.get("input")
    shown = (
        json.dumps(val) if isinstance(val, str | int | float | bool | list | None) else repr(val)
    )
    if len(shown) > 60:
        shown = shown[:57] + "..."
    if err["type"] in ("tuple_type", "too_short", "too_long") and _is_pair(_plain(err["loc"])):
        msg = "a list [min, max] is wanted"
    return f"{loc} = {shown}: {msg}"


def _plain(loc: tuple) -> tuple:
    """A pydantic error location without its validator tags (``function-after[...]``)."""
    return tuple(p for p in loc if not (isinstance(p, str) and p.startswith("function-")))


def _where(err: ErrorDetails, places: dict) -> tuple[int, int] | None:
    """(line, column) of the offending key (or its value) in the TOML text."""
    from datafactory.tomlpos import place_of

    loc = _plain(err["loc"])
    found = None
    if err["type"] == "value_error":  # a table's validator names its key first
        first = err["msg"].removeprefix("Value error, ").split(" ", 1)[0]
        found = place_of(places, (*loc, first)) if (*loc, first) in places else None
    found = found or place_of(places, loc)
    if found is None:
        return None
    place, exact = found
    use_value = exact and err["type"] != "extra_forbidden"
    return place.line, place.value_col if use_value else place.key_col


def parse_manifest(data: dict, source: str = "<manifest>", text: str | None = None) -> Manifest:
    """Validate a manifest's table. ``text``, the TOML it was read from, lets each problem
    name its line and column; a :class:`ManifestError` lists every problem in ``problems``
    (one line each) and joins them with "; " in its message."""
    try:
        return Manifest.model_validate(data)
    except ValidationError as exc:
        from datafactory.tomlpos import key_places

        places = key_places(text) if text is not None else {}
        found = sorted(  # in the order of the file; those without a place last
            ((_where(e, places) or (1 << 30, 0), _describe(e)) for e in exc.errors()),
            key=lambda f: f[0],
        )
        problems = [
            (f"line {line}, column {col}: " if line < 1 << 30 else "") + what
            for (line, col), what in found
        ]
        raise ManifestError(
            f"{source}: " + "; ".join(problems), tuple(f"{source}: {p}" for p in problems)
        ) from None


MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".off", ".ply", ".stl")
"""What a directory in ``[scenes] files`` contributes: files with these suffixes."""


def _scene_paths(base: Path, entry: str, where: str) -> list[Path]:
    """The resolved files of one ``[scenes] files`` entry: a file, a glob (sorted) or a
    directory (its mesh files, recursively, sorted)."""
    import glob

    p = base / entry
    if any(c in entry for c in "*?["):
        hits = sorted(
            Path(h).resolve() for h in glob.glob(str(p), recursive=True) if Path(h).is_file()
        )
        if not hits:
            raise ManifestError(f"{where}: the glob matches no file (looked in {base.resolve()})")
        return hits
    if p.is_dir():
        hits = sorted(
            q.resolve() for q in p.rglob("*") if q.is_file() and q.suffix.lower() in MESH_SUFFIXES
        )
        if not hits:
            raise ManifestError(
                f"{where}: the directory {p.resolve()} holds no mesh file "
                f"({', '.join(MESH_SUFFIXES)})"
            )
        return hits
    return [p.resolve()]


def load_manifest(path: Path | str, check_files: bool = True) -> Manifest:
    """Read and validate a manifest; scene file paths become absolute (relative to it)."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"{path}: manifest file not found")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ManifestError(
            f"{path}: not UTF-8 text (byte {exc.start} is 0x{exc.object[exc.start]:02x}); "
            "a manifest is a TOML file in UTF-8"
        ) from None
    except OSError as exc:
        raise ManifestError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ManifestError(f"{path}: not valid TOML: {exc}") from None
    man = parse_manifest(data, str(path), text)
    if man.scenes.files:
        resolved = []
        roots = (path.parent.resolve(), Path.cwd().resolve())
        for i, f in enumerate(man.scenes.files):
            where = f"{path}: [scenes].files[{i}] = {json.dumps(f)}"
            for p in _scene_paths(path.parent, f, where):
                if not man.scenes.allow_outside_paths and not any(
                    p.is_relative_to(r) for r in roots
                ):
                    raise ManifestError(
                        f"{where}: resolves to {p}, outside the manifest's folder and the "
                        "working directory; move the file, or set [scenes] allow_outside_paths = true"
                    )
                if check_files and not p.is_file():
                    raise ManifestError(
                        f"{where}: no such file (looked for {p}); paths are relative to the manifest"
                    )
                resolved.append(str(p))
        man = derive(man, scenes={"files": resolved})
    if man.poses.file is not None:
        man = _with_pose_file(man, path, check_files)
    return man


def _with_pose_file(man: Manifest, path: Path, check_files: bool) -> Manifest:
    """``man`` with ``[poses] file`` made absolute and its sha256 filled in, after checking
    that the file is a poses file of this manifest's scenes."""
    from datafactory.posefile import check_against, file_sha256, read_pose_file

    assert man.poses.file is not None
    p = Path(man.poses.file).expanduser()
    p = (p if p.is_absolute() else path.parent / p).resolve()
    where = f"{path}: [poses].file = {json.dumps(man.poses.file)}"
    if not p.is_file():
        if not check_files:
            return derive(man, poses={"file": str(p)})
        raise ManifestError(
            f"{where}: no such file (looked for {p}); paths are relative to the manifest"
        )
    sha = file_sha256(p)
    if man.poses.file_sha256 is not None and man.poses.file_sha256 != sha:
        raise ManifestError(
            f"{where}: its sha256 is {sha[:12]}..., not the {man.poses.file_sha256[:12]}... "
            "[poses].file_sha256 pins; the file changed"
        )
    pf = read_pose_file(p)
    sc = man.scenes.model_dump(mode="json")
    check_against(pf, man.run.seed, sc, man.scenes.n_scenes, where)
    return derive(man, poses={"file": str(p), "file_sha256": sha})
