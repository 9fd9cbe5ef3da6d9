"""What every array of a shard is: the one table the writer, ``verify``, the dataset card and
the exports read.

Each :class:`ArraySpec` gives an array's shape in symbols (N samples, H x W pixels, K
candidates), its dtype, the Zarr v3 ``dimension_names`` it is written with, and the
attributes that say what a value means (``units`` in UDUNITS spelling, as xarray and CF
tools read them; ``long_name``; ``description``; ``frame`` where a value has one). The
group's attributes say the camera model and the label method (:func:`group_attrs`).

None of this touches an array's bytes: attributes sit in the arrays' ``zarr.json``, and
the checksums in a shard manifest are over the data alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from datafactory.camera import Intrinsics
from datafactory.errors import ShardError
from datafactory.manifest import Manifest

IMAGE_FRAME = (
    "image: x right (column), y down (row), pixel centres at integer coordinates, "
    "the top-left pixel's centre at (0, 0)"
)
CAMERA_FRAME = "camera: OpenCV, x right, y down, z forward (the optical axis), metres"
WORLD_FRAME = "world: z up, metres (the scene's frame; imported scenes converted to it)"

Role = Literal["capture", "label", "optional"]


@dataclass(frozen=True)
class ArraySpec:
    """One array of a shard.

    ``shape`` uses the symbols N (samples in the shard), H, W (image rows, columns) and K
    (candidates); ``dims`` names each axis (the same name always has the same length
    within a shard, so xarray can align them). ``per_sample``: the first axis is the
    sample; otherwise the array is stored once per shard.
    """

    name: str
    shape: tuple[str | int, ...]
    dims: tuple[str, ...]
    dtype: str
    role: Role
    long_name: str
    description: str
    units: str | None = None
    frame: str | None = None

    @property
    def per_sample(self) -> bool:
        return bool(self.shape) and self.shape[0] == "N"

    def attrs(self) -> dict[str, Any]:
        """The array's Zarr attributes."""
        out: dict[str, Any] = {"long_name": self.long_name, "description": self.description}
        if self.units is not None:
            out["units"] = self.units
        if self.frame is not None:
            out["frame"] = self.frame
        return out

    def shape_text(self) -> str:
        return (
            "("
            + ", ".join(str(s) for s in self.shape)
            + ("," if len(self.shape) == 1 else "")
            + ")"
        )


ARRAYS: tuple[ArraySpec, ...] = (
    # -- captures ---------------------------------------------------------------------------
    ArraySpec(
        "rgb",
        ("N", "H", "W", 3),
        ("sample", "y", "x", "channel"),
        "uint8",
        "capture",
        "colour image",
        "sRGB colour of each pixel, 0-255, channels in the order R, G, B",
        units="1",
        frame=IMAGE_FRAME,
    ),
    ArraySpec(
        "depth",
        ("N", "H", "W"),
        ("sample", "y", "x"),
        "float32",
        "capture",
        "depth along the pixel ray",
        "distance in metres from the camera centre to the first surface along the pixel's "
        "ray (not the z coordinate); 0 where the ray hits nothing (a miss)",
        units="m",
        frame=IMAGE_FRAME,
    ),
    ArraySpec(
        "pose",
        ("N", 4, 4),
        ("sample", "pose_row", "pose_col"),
        "float64",
        "capture",
        "camera pose T_world_cam",
        "4x4 rigid transform from camera to world coordinates (p_world = T @ p_cam); the "
        "camera frame is OpenCV's (x right, y down, z forward); translation in metres",
        units="m",
        frame=f"T_world_cam; {CAMERA_FRAME}; {WORLD_FRAME}",
    ),
    ArraySpec(
        "scene_id",
        ("N",),
        ("sample",),
        "int32",
        "capture",
        "scene index",
        "the scene the sample was captured in: a key of the run index's 'scenes' "
        "(OUT/scenes/scene-NNNNN.npz)",
    ),
    ArraySpec(
        "intrinsics",
        (3, 3),
        ("intrinsics_row", "intrinsics_col"),
        "float64",
        "capture",
        "pinhole camera matrix",
        "[[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels; pixel centres at integer "
        "coordinates, so a centred camera has cx = (W - 1) / 2, cy = (H - 1) / 2; "
        "stored once per shard",
        units="pixel",
        frame=IMAGE_FRAME,
    ),
    # -- labels -----------------------------------------------------------------------------
    ArraySpec(
        "goto",
        ("N", 2),
        ("sample", "xy"),
        "float32",
        "label",
        "Goto pixel",
        "image point (x, y) to fly towards: the candidate pixels weighted by w = N^2 / sum "
        "N^2 of their unseen counts N; the deepest pixel when the sample is non-exposing",
        units="pixel",
        frame=IMAGE_FRAME,
    ),
    ArraySpec(
        "lookat",
        ("N", 2),
        ("sample", "xy"),
        "float32",
        "label",
        "Lookat pixel",
        "image point (x, y) to look at: the candidates' unseen centroids with the same "
        "weights as goto; the deepest pixel when the sample is non-exposing",
        units="pixel",
        frame=IMAGE_FRAME,
    ),
    ArraySpec(
        "unseen_count",
        ("N", "K"),
        ("sample", "candidate"),
        "int32",
        "label",
        "unseen count per candidate",
        "pixels of candidate k's view that show surface not seen from the capture (not "
        'painted), or under [labels] count = "voxels" the distinct surface voxels those '
        "pixels show (the group's labels.count says which); 0 for an invalid candidate",
        units="1",
    ),
    ArraySpec(
        "unseen_pixels",
        ("N", "K"),
        ("sample", "candidate"),
        "int32",
        "optional",  # under [labels] count = "voxels" only
        "unseen pixels per candidate",
        "pixels of candidate k's view that show surface not seen from the capture, stored "
        'when unseen_count counts voxels ([labels] count = "voxels"): the non-exposing '
        "test reads these, the paper's fraction of the image; 0 for an invalid candidate",
        units="1",
    ),
    ArraySpec(
        "unseen_centroid",
        ("N", "K", 2),
        ("sample", "candidate", "xy"),
        "float32",
        "label",
        "centroid of the unseen pixels per candidate",
        "mean (x, y) of candidate k's unseen pixels, in its own view; NaN where the count is 0",
        units="pixel",
        frame=IMAGE_FRAME,
    ),
    ArraySpec(
        "candidate_valid",
        ("N", "K"),
        ("sample", "candidate"),
        "bool",
        "label",
        "candidate move is collision-free",
        "true when the capture depth at candidate k's pixel is 0 (open space) or at least "
        "step_m + clearance_m: the move of step_m along its ray hits nothing",
    ),
    ArraySpec(
        "non_exposing",
        ("N",),
        ("sample",),
        "bool",
        "label",
        "no candidate exposes enough",
        "true when no candidate's unseen pixels reach non_exposing_fraction of the image; "
        "goto and lookat are then the deepest pixel",
    ),
    ArraySpec(
        "blocked",
        ("N",),
        ("sample",),
        "bool",
        "optional",  # written by labellers from the release that added it on
        "no candidate move is valid",
        "true when every candidate move collides (candidate_valid all false)",
    ),
    ArraySpec(
        "candidate_pixels",
        ("K", 2),
        ("candidate", "xy"),
        "float32",
        "label",
        "candidate pixels",
        "image point (x, y) of candidate k, the centre of cell k of a kx x ky grid "
        "(row-major, top row first); the candidate moves step_m along its ray; stored once "
        "per shard",
        units="pixel",
        frame=IMAGE_FRAME,
    ),
    ArraySpec(
        "candidate_rgb",
        ("N", "K", "H", "W", 3),
        ("sample", "candidate", "y", "x", "channel"),
        "uint8",
        "optional",
        "candidate views with the paint",
        "sRGB view from candidate k with the capture's seen surface painted red "
        "([labels] store_candidate_rgb)",
        units="1",
        frame=IMAGE_FRAME,
    ),
)
"""Every array a shard may hold, in the order the card lists them."""

SCHEMA: dict[str, ArraySpec] = {a.name: a for a in ARRAYS}


def spec(name: str) -> ArraySpec:
    """The spec of array ``name``; a :class:`ShardError` for an array the table lacks."""
    try:
        return SCHEMA[name]
    except KeyError:
        raise ShardError(
            f"array {name!r} has no description in datafactory/io/schema.py ARRAYS; "
            f"described: {', '.join(SCHEMA)}"
        ) from None


def required(labels: bool) -> list[ArraySpec]:
    """The arrays a shard must hold (captures, plus labels when ``labels``)."""
    roles = {"capture", "label"} if labels else {"capture"}
    return [a for a in ARRAYS if a.role in roles]


def group_attrs(man: Manifest) -> dict:
    """A shard group's attributes: the camera model and, when labelled, the label method."""
    c, lab = man.camera, man.labels
    intr = Intrinsics.from_fov(c.width, c.height, c.fov_deg)
    out: dict = {
        "camera": {
            "model": "pinhole",
            "convention": CAMERA_FRAME,
            "pixel_centres": "integer coordinates; the top-left pixel's centre is (0, 0)",
            "depth": "metres along the pixel ray (distance to the camera centre), 0 = no hit",
            "pose": "T_world_cam (camera to world)",
            "width": intr.width,
            "height": intr.height,
            "fov_x_deg": float(c.fov_deg),
            "fx": float(intr.fx),
            "fy": float(intr.fy),
            "cx": float(intr.cx),
            "cy": float(intr.cy),
        }
    }
    if lab.enabled:
        kx, ky = lab.grid
        out["labels"] = {
            "method": lab.method,
            "mode": lab.mode,
            "grid": [kx, ky],
            "candidates": kx * ky,
            "step_m": float(lab.step_m),
            "non_exposing_fraction": float(lab.non_exposing_fraction),
            "delta_e_threshold": float(lab.delta_e_threshold),
            "weights": "w = N^2 / sum N^2 over the candidates' unseen counts N",
            "count": f"N = a candidate's unseen {lab.counted}"
            + (f" (distinct cells of {lab.count_voxel_m} m)" if lab.count == "voxels" else ""),
        }
    return out
