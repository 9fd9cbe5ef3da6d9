"""``[scenes]`` and ``[scenes.procedural]``: which scenes a run makes or imports, and the
floor plans of the procedural ones (:mod:`datafactory.scenes.procedural`)."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, Strict, model_validator

from datafactory.config.fields import Bool, Fraction, Str, StrictModel


class ProceduralConfig(StrictModel):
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


class ScenesSection(StrictModel):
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
