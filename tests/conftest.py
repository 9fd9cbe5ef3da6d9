"""Shared fixtures: a tiny box room, a cube, a small camera, a seeded rng."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from datafactory.camera import Intrinsics
from datafactory.scenes.mesh import Materials, Pattern, SceneMesh


def one_material(color_a=(90, 140, 200), color_b=(40, 90, 160), pattern=Pattern.NOISE) -> Materials:
    return Materials(
        np.array([color_a], np.uint8),
        np.array([color_b], np.uint8),
        np.array([int(pattern)], np.int32),
        np.array([0.5], np.float32),
        np.array([3], np.int32),
    )


def mesh_part(
    mesh: trimesh.Trimesh,
    invert: bool = False,
    material: Materials | None = None,
    name: str = "part",
) -> SceneMesh:
    faces = np.asarray(mesh.faces, np.int32)
    if invert:  # normals into the box: its inside is free space
        faces = faces[:, ::-1].copy()
    mat = material or one_material()
    return SceneMesh(
        np.asarray(mesh.vertices, np.float64), faces, np.zeros(len(faces), np.int32), mat, name
    )


def box_room(size=(6.0, 4.0, 3.0)) -> SceneMesh:
    """A closed room [0, sx] x [0, sy] x [0, sz], normals pointing inwards."""
    sx, sy, sz = size
    room = trimesh.creation.box(
        extents=size, transform=trimesh.transformations.translation_matrix([sx / 2, sy / 2, sz / 2])
    )
    return mesh_part(room, invert=True, name="box-room")


def room_with_box(
    room_size=(6.0, 4.0, 3.0), box_center=(3.0, 2.0, 1.0), box_size=(1.0, 1.0, 2.0)
) -> SceneMesh:
    room = box_room(room_size)
    box = trimesh.creation.box(
        extents=box_size, transform=trimesh.transformations.translation_matrix(box_center)
    )
    cube = mesh_part(box, material=one_material((200, 200, 90), (150, 150, 60), Pattern.CHECKER))
    return SceneMesh.merge([room, cube], "room-with-box", "procedural")


@pytest.fixture
def tiny_intr() -> Intrinsics:
    return Intrinsics.from_fov(64, 48, 90.0, 90.0)


@pytest.fixture
def paper_intr() -> Intrinsics:
    return Intrinsics.from_fov(224, 224, 90.0)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(1234))


@pytest.fixture
def room() -> SceneMesh:
    return box_room()


def cam_pose(pos, yaw: float = 0.0, pitch: float = 0.0, roll: float = 0.0):
    """A :class:`~datafactory.camera.Pose` at ``pos`` (metres) with yaw/pitch/roll in radians (z up)."""
    from datafactory.camera import Pose, rotation_from_ypr

    T = np.eye(4)
    T[:3, :3] = rotation_from_ypr(yaw, pitch, roll)
    T[:3, 3] = pos
    return Pose(T)


def paint_overlay(renderer, depth_m, intr, pose, cfg=None):
    """(PaintMesh, overlay) of a capture, painted with ``cfg`` (default LabelsSection())."""
    from datafactory.manifest import LabelsSection
    from datafactory.stages.paint import paint

    pm = paint(depth_m, intr, pose, cfg or LabelsSection())
    return pm, renderer.make_overlay(pm.vertices, pm.faces)
