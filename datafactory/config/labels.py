"""``[labels]``: how the Goto and Lookat labels of a capture are made, and what they mean
(:attr:`LabelsSection.MEANING`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal

from pydantic import Field, Strict

from datafactory.config.fields import Bool, Fraction, StrictModel
from datafactory.config.registry import LABELLERS

if TYPE_CHECKING:
    LabellerName = str
else:  # the registry's names, not restated
    LabellerName = LABELLERS.literal()


class LabelsSection(StrictModel):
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
