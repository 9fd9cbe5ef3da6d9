"""`datafactory view`: one sample of a finished run in 3D, as a rerun recording.

What a label is made of, in the scene it was made in: the scene mesh, the capture
camera (a pinhole frustum with its image and depth), the depth back-projected to world
points, the painted mesh the labeller renders the candidates against
(:func:`datafactory.stages.paint.paint`), the K candidate cameras (valid or
not, with their unseen-pixel counts) and the Goto and Lookat rays.

:func:`sample_view` reads and computes (numpy only); :func:`log_sample` logs to a
rerun stream; :func:`write_recording` writes an ``.rrd`` file or opens the viewer.
rerun-sdk is an optional extra (``pip install 'datafactory[view]'``), imported only here.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.errors import DatafactoryError, ShardError
from datafactory.io.dataset import open_dataset
from datafactory.io.location import Location, local_copy
from datafactory.manifest import parse_manifest
from datafactory.render.base import PAINT_RGB
from datafactory.scenes.mesh import SceneMesh
from datafactory.stages.backproject import backproject_depth
from datafactory.stages.candidates import candidate_pixels, candidate_poses, candidate_valid
from datafactory.stages.paint import PaintMesh, paint
from datafactory.types import F32, F64, U8, Bool

if TYPE_CHECKING:
    import rerun as rr

ENTITIES: dict[str, str] = {
    "world/scene": "the scene mesh, one colour per face",
    "world/camera": "the capture camera: T_world_cam and its pinhole (frustum)",
    "world/camera/image": "the capture's RGB image in the frustum",
    "world/camera/image/depth": "the capture's depth image, metres",
    "world/camera/image/labels": "the Goto and Lookat pixels on the image",
    "world/depth_points": "the depth back-projected to world points, in the pixels' colours",
    "world/paint": "the painted mesh of the capture (kept triangles and splats), paint red",
    "world/candidates": "the K candidate cameras' centres, green when valid",
    "world/goto": "the ray from the camera through the Goto pixel, to the surface it hits",
    "world/lookat": "the ray from the camera through the Lookat pixel, to the surface it hits",
}
"""Every entity a recording of :func:`log_sample` holds (candidate frustums come in
addition, as ``world/candidates/k00`` ...), and what it shows."""

GOTO_RGB = (40, 200, 255)
LOOKAT_RGB = (255, 200, 0)
VALID_RGB, INVALID_RGB = (60, 200, 60), (120, 120, 120)
CANDIDATE_PLANE_M = 0.15
"""Drawn depth of a candidate's frustum (the capture's is the label step)."""


@dataclass(frozen=True)
class SampleView:
    """One sample and what its label is made of; lengths in metres, world frame z up.

    rgb : (H, W, 3) uint8; depth_m : (H, W) float32, metres along the ray, 0 = no hit.
    points, point_rgb : (P, 3) float64 world points of the pixels with depth, (P, 3) uint8.
    candidate_T : (K, 4, 4) float64 T_world_cam of the candidates (a ``step_m`` move).
    candidate_ok : (K,) bool, the move is collision-free.
    unseen : (K,) int32 unseen-pixel counts, or None (labels off).
    goto, lookat : (2,) float32 pixel (x, y), or None (labels off).
    """

    index: int
    scene_id: int
    scene: SceneMesh
    intr: Intrinsics
    pose: Pose
    rgb: U8
    depth_m: F32
    points: F64
    point_rgb: U8
    paint: PaintMesh
    step_m: float
    candidate_T: F64
    candidate_ok: Bool
    unseen: np.ndarray | None
    goto: F32 | None
    lookat: F32 | None


def _intrinsics(K: F64, shape: tuple[int, ...]) -> Intrinsics:
    h, w = shape[:2]
    return Intrinsics(
        int(w), int(h), float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    )


def sample_view(root: str | Location, i: int) -> SampleView:
    """Read sample ``i`` of the finished run at ``root`` and its scene from ``OUT/scenes/``;
    back-project and paint its depth as the labeller does."""
    ds = open_dataset(root)
    if not 0 <= i < len(ds):
        raise ShardError(f"--sample {i}: the run has samples 0..{len(ds) - 1}")
    man = parse_manifest(ds.manifest, f"{ds.run_dir.index_path} [manifest]")
    names: list[str] = ["rgb", "depth", "pose", "scene_id"]
    labelled = all(n in ds.arrays for n in ("goto", "lookat", "candidate_valid"))
    if labelled:
        names += ["goto", "lookat", "candidate_valid", "unseen_count"]
    s = ds.get(i, tuple(names))
    depth = np.asarray(s["depth"], np.float32)
    rgb = np.asarray(s["rgb"], np.uint8)
    intr = _intrinsics(ds.intrinsics, depth.shape)
    pose = Pose(np.asarray(s["pose"], np.float64))
    scene_id = int(s["scene_id"])
    scene = SceneMesh.load(local_copy(ds.scene_path(scene_id)))
    bp = backproject_depth(depth, intr, pose)
    lab = man.labels
    if labelled:
        pix = ds.shard_array("candidate_pixels")  # one grid for the run: every shard's
        ok = np.asarray(s["candidate_valid"], bool)
    else:
        pix = candidate_pixels(intr, *lab.grid)
        ok = candidate_valid(depth, pix, lab.step_m, man.poses.clearance_m)
    return SampleView(
        index=i,
        scene_id=scene_id,
        scene=scene,
        intr=intr,
        pose=pose,
        rgb=rgb,
        depth_m=depth,
        points=bp.points[bp.valid],
        point_rgb=rgb[bp.valid],
        paint=paint(depth, intr, pose, lab),
        step_m=lab.step_m,
        candidate_T=candidate_poses(pose, intr, pix, lab.step_m),
        candidate_ok=ok,
        unseen=np.asarray(s["unseen_count"]) if labelled else None,
        goto=np.asarray(s["goto"], np.float32) if labelled else None,
        lookat=np.asarray(s["lookat"], np.float32) if labelled else None,
    )


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise DatafactoryError(
            "datafactory view needs rerun-sdk: pip install 'datafactory[view]'"
        ) from None
    return rerun


def _pinhole(rr: Any, intr: Intrinsics, plane_m: float, rgb: tuple[int, int, int]) -> Any:
    # rerun puts pixel centres at half-integers (the image's corner is (0, 0)); ours are
    # at integers (camera.py), so the principal point moves by half a pixel.
    K = intr.K
    K[:2, 2] += 0.5
    return rr.Pinhole(
        image_from_camera=K,
        resolution=[intr.width, intr.height],
        camera_xyz=rr.ViewCoordinates.RDF,  # OpenCV: x right, y down, z forward
        image_plane_distance=plane_m,
        color=rgb,
    )


def _ray_to_surface(v: SampleView, pixel: F32) -> tuple[F64, F64]:
    """Origin and vector of the ray through ``pixel`` up to the depth at its nearest pixel
    (``step_m`` where that pixel has no depth)."""
    x, y = (float(c) for c in pixel)
    d = float(v.depth_m[int(round(y)), int(round(x))])
    ray_cam = pixel_rays(v.intr, np.array([x]), np.array([y]))[0]
    return v.pose.t, v.pose.R @ ray_cam * (d if d > 0 else v.step_m)


def log_sample(rec: rr.RecordingStream, v: SampleView) -> None:
    """Log ``v`` to ``rec`` under the :data:`ENTITIES` paths (all static: one moment)."""
    rr = _rerun()
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)  # scenes are z up
    # One colour per face: rerun colours vertices, so every face gets its own three.
    tri = v.scene.vertices[v.scene.faces].reshape(-1, 3)
    rec.log(
        "world/scene",
        rr.Mesh3D(
            vertex_positions=tri,
            triangle_indices=np.arange(len(tri), dtype=np.uint32).reshape(-1, 3),
            vertex_colors=np.repeat(v.scene.face_colors()[:, :3], 3, axis=0),
        ),
        static=True,
    )
    rec.log(
        "world/camera",
        rr.Transform3D(translation=v.pose.t, mat3x3=v.pose.R),
        _pinhole(rr, v.intr, v.step_m, (255, 255, 255)),
        static=True,
    )
    rec.log("world/camera/image", rr.Image(v.rgb), static=True)
    rec.log("world/camera/image/depth", rr.DepthImage(v.depth_m, meter=1.0), static=True)
    rec.log(
        "world/depth_points", rr.Points3D(v.points, colors=v.point_rgb, radii=0.01), static=True
    )
    pm = v.paint
    used = np.unique(pm.faces)
    remap = np.full(len(pm.vertices), -1, np.int64)
    remap[used] = np.arange(len(used))
    rec.log(
        "world/paint",
        rr.Mesh3D(
            vertex_positions=pm.vertices[used],
            triangle_indices=remap[pm.faces].astype(np.uint32),
            albedo_factor=(*PAINT_RGB, 255),
        ),
        static=True,
    )
    colours = np.where(v.candidate_ok[:, None], VALID_RGB, INVALID_RGB).astype(np.uint8)
    labels = [
        f"k{k}: "
        + ("valid" if ok else "would collide")
        + (f", {int(v.unseen[k])} unseen px" if v.unseen is not None and ok else "")
        for k, ok in enumerate(v.candidate_ok)
    ]
    rec.log(
        "world/candidates",
        rr.Points3D(v.candidate_T[:, :3, 3], colors=colours, radii=0.03, labels=labels),
        static=True,
    )
    for k, T in enumerate(v.candidate_T):
        rgb = tuple(int(c) for c in colours[k])
        rec.log(
            f"world/candidates/k{k:02d}",
            rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            _pinhole(rr, v.intr, CANDIDATE_PLANE_M, (rgb[0], rgb[1], rgb[2])),
            static=True,
        )
    if v.goto is None or v.lookat is None:
        return
    pixels, colors = [], []
    for name, px, rgb in (("goto", v.goto, GOTO_RGB), ("lookat", v.lookat, LOOKAT_RGB)):
        origin, vector = _ray_to_surface(v, px)
        rec.log(
            f"world/{name}",
            rr.Arrows3D(
                origins=[origin], vectors=[vector], colors=[rgb], labels=[name], radii=0.01
            ),
            static=True,
        )
        pixels.append(np.asarray(px, np.float64) + 0.5)  # rerun's pixel centres, as above
        colors.append(rgb)
    rec.log(
        "world/camera/image/labels",
        rr.Points2D(pixels, colors=colors, labels=["goto", "lookat"], radii=3.0),
        static=True,
    )


def write_recording(
    root: str | Location, i: int, out: Path | None, spawn: bool = False
) -> SampleView:
    """Sample ``i`` of the run at ``root`` to the rerun recording ``out`` (an ``.rrd``
    file), or to a viewer it starts when ``spawn`` (needs a display)."""
    rr = _rerun()
    v = sample_view(root, i)
    rec = rr.RecordingStream("datafactory", recording_id=f"{root}#{i}")
    if spawn:
        rec.spawn()
    else:
        assert out is not None
        out.parent.mkdir(parents=True, exist_ok=True)
        rec.save(out)
    log_sample(rec, v)
    rec.flush()
    rec.disconnect()
    return v
