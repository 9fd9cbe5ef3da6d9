"""Moves from Goto and Lookat pixels, and collisions by bounding box and by contact."""

from __future__ import annotations

import math

import numpy as np
import trimesh
from conftest import box_room, cam_pose, mesh_part, one_material, room_with_box

from datafactory.flights.motion import (
    Collider,
    Command,
    lookat_yaw,
    next_pose,
    object_boxes,
    segment_crosses_boxes,
)
from datafactory.render import make_renderer
from datafactory.scenes.mesh import SceneMesh


def test_goto_centre_flies_along_the_principal_axis(tiny_intr):
    pose = cam_pose([1.0, 2.0, 1.5], yaw=0.3, pitch=0.2)
    c = Command.pixels(
        np.array([tiny_intr.cx, tiny_intr.cy]), np.array([tiny_intr.cx, tiny_intr.cy])
    )
    nxt = next_pose(pose, c, tiny_intr, 1.0, 90.0, level=False)
    np.testing.assert_allclose(nxt.t - pose.t, pose.R[:, 2], atol=1e-12)
    np.testing.assert_allclose(nxt.R, pose.R, atol=1e-12)  # the centre Lookat: no turn


def test_lookat_yaw_is_the_pixel_angle_and_is_clamped_to_the_fov(tiny_intr):
    pose = cam_pose([1.0, 2.0, 1.5], yaw=0.5)
    u = tiny_intr.cx + 10.0  # right of centre: turn right (negative yaw about +z)
    got = lookat_yaw(pose, tiny_intr, np.array([u, tiny_intr.cy], np.float32), 90.0)
    assert math.isclose(got, -math.atan(10.0 / tiny_intr.fx), abs_tol=1e-6)
    far = lookat_yaw(
        pose, tiny_intr, np.array([10 * tiny_intr.width, tiny_intr.cy], np.float32), 60.0
    )
    assert math.isclose(far, -math.radians(30.0))


def test_2d_moves_keep_the_camera_level_at_its_height(tiny_intr):
    rng = np.random.default_rng(5)
    pose = cam_pose([1.0, 2.0, 1.5], yaw=1.0)
    for _ in range(30):
        g, look = rng.random((2, 2)) * [tiny_intr.width, tiny_intr.height]
        pose2 = next_pose(pose, Command.pixels(g, look), tiny_intr, 1.0, 90.0, level=True)
        assert math.isclose(pose2.t[2], 1.5, abs_tol=1e-12)
        assert math.isclose(float(np.linalg.norm(pose2.t - pose.t)), 1.0, rel_tol=1e-12)
        # level: the optical axis and image x stay horizontal, image y points down
        assert abs(pose2.R[2, 2]) < 1e-12 and abs(pose2.R[2, 0]) < 1e-12
        assert math.isclose(pose2.R[2, 1], -1.0, abs_tol=1e-12)
        pose = pose2


def test_3d_turns_keep_pitch_and_roll(tiny_intr):
    pose = cam_pose([1.0, 2.0, 1.5], yaw=0.2, pitch=0.25, roll=0.05)
    nxt = next_pose(pose, Command(None, None, 0.7), tiny_intr, 1.0, 90.0, level=False)
    np.testing.assert_allclose(nxt.t, pose.t)
    ref = cam_pose([1.0, 2.0, 1.5], yaw=0.9, pitch=0.25, roll=0.05)
    np.testing.assert_allclose(nxt.R, ref.R, atol=1e-12)


def test_segment_box_closed_forms():
    boxes = np.array([[[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]])
    seg = segment_crosses_boxes
    assert seg(np.array([-1.0, 0.5, 0.5]), np.array([0.5, 0.5, 0.5]), boxes)[0]  # enters
    assert not seg(np.array([-1.0, 0.5, 0.5]), np.array([-0.01, 0.5, 0.5]), boxes)[0]  # stops short
    assert seg(np.array([-1.0, 0.5, 0.5]), np.array([2.0, 0.5, 0.5]), boxes)[0]  # through
    assert not seg(np.array([-1.0, 1.5, 0.5]), np.array([2.0, 1.5, 0.5]), boxes)[0]  # beside
    assert seg(np.array([-1.0, 1.0, 0.5]), np.array([2.0, 1.0, 0.5]), boxes)[0]  # grazes a face
    assert not seg(np.array([0.5, 2.0, 0.5]), np.array([2.0, 0.5, 0.5]), boxes)[0]  # past a corner
    assert seg(np.array([0.5, 1.4, 0.5]), np.array([1.4, 0.5, 0.5]), boxes)[0]  # cuts the corner


def _room_with_rotated_box() -> SceneMesh:
    room = box_room((6.0, 4.0, 3.0))
    T = trimesh.transformations.rotation_matrix(math.pi / 4, [0, 0, 1])
    T[:3, 3] = [3.0, 2.0, 1.0]
    box = mesh_part(
        trimesh.creation.box(extents=(1.0, 1.0, 2.0), transform=T), material=one_material()
    )
    return SceneMesh.merge([room, box], "rotated", "procedural")


def test_objects_are_connected_components_and_the_enclosure_is_left_out():
    scene = room_with_box()
    boxes = object_boxes(scene.vertices, scene.faces)
    assert len(boxes) == 2
    r = make_renderer("raycast", scene, threads=1)
    col = Collider.for_start(r, boxes, np.array([1.0, 1.0, 1.0]), "bbox", 0.0)
    assert len(col.boxes) == 1  # the room contains the start: an enclosure, not an obstacle
    np.testing.assert_allclose(col.boxes[0], [[2.5, 1.5, 0.0], [3.5, 2.5, 2.0]])


def test_bounding_box_is_stricter_than_contact():
    scene = _room_with_rotated_box()
    r = make_renderer("raycast", scene, threads=1)
    boxes = object_boxes(scene.vertices, scene.faces)
    h = math.sqrt(0.5)  # the rotated unit box spans +-0.707 m in x and y
    start = np.array([3.0 - h - 0.5, 2.0 + h - 0.1, 1.0])
    bbox_rule = Collider.for_start(r, boxes, start, "bbox", 0.0)
    contact_rule = Collider.for_start(r, boxes, start, "contact", 0.0)
    # Past the box's corner: inside its bounding box, clear of its faces.
    p1 = start + np.array([0.6, 0.0, 0.0])
    assert bbox_rule.check(start, p1) == (True, False)
    assert bbox_rule.ends_flight(True, False) and not contact_rule.ends_flight(True, False)
    # Straight into it: both.
    assert bbox_rule.check(np.array([1.0, 2.0, 1.0]), np.array([2.9, 2.0, 1.0])) == (True, True)
    # A margin grows the boxes.
    wide = Collider.for_start(r, boxes, np.array([1.0, 1.0, 1.0]), "bbox", 0.5)
    assert wide.check(np.array([1.0, 2.0, 1.0]), np.array([1.9, 2.0, 1.0]))[0]
    assert not bbox_rule.check(np.array([1.0, 2.0, 1.0]), np.array([1.9, 2.0, 1.0]))[0]


def _planes_depth(intr, wall_z: float, ceiling_y: float | None = None) -> np.ndarray:
    """Depth along each ray of ``intr`` (camera frame, y down) of a wall z = wall_z and,
    optionally, a ceiling y = ceiling_y < 0 above the camera: the nearer hit."""
    from datafactory.camera import pixel_rays

    r = pixel_rays(intr)
    t = wall_z / r[..., 2]
    if ceiling_y is not None:
        up = r[..., 1] < 0
        tc = np.where(up, ceiling_y / np.where(up, r[..., 1], -1.0), np.inf)
        t = np.minimum(t, tc)
    return t.astype(np.float32)


def test_a_swept_body_clears_a_far_wall_and_hits_a_near_one_or_a_low_ceiling():
    from datafactory.camera import Intrinsics
    from datafactory.flights.motion import sweep_clear

    intr = Intrinsics.from_fov(64, 48, 90.0)
    fwd = np.array([0.0, 0.0, 1.0])
    wall = _planes_depth(intr, 2.0)
    assert sweep_clear(wall, intr, fwd, 1.0, 0.3)  # the wall is 1 m past the end
    assert not sweep_clear(wall, intr, fwd, 1.8, 0.3)  # 0.2 m past it: inside the body
    # a ceiling 0.2 m above the move: a body of 0.3 m touches it, one of 0.1 m does not,
    # while the one-pixel rule (the wall's 5 m at the centre) sees nothing near at all
    low = _planes_depth(intr, 5.0, ceiling_y=-0.2)
    assert low[24, 32] > 4.9
    assert not sweep_clear(low, intr, fwd, 1.0, 0.3)
    assert sweep_clear(low, intr, fwd, 1.0, 0.1)
    # what lies behind the start along the move never blocks it; no hit is open space
    assert sweep_clear(wall, intr, -fwd, 1.0, 0.3)
    assert sweep_clear(np.zeros_like(wall), intr, fwd, 1.0, 0.3)


def test_the_swept_body_touches_exactly_when_it_comes_within_its_radius():
    """A sphere of radius r swept past the box's face at a gap g touches when g < r and
    keeps clear when g >= r + SWEEP_STEP_M / 2 (the test's stated tolerance); radius 0
    is the segment's ray cast; a sweep ending at the face touches at its end only."""
    from datafactory.stages.obstacles import SWEEP_STEP_M

    scene = room_with_box()  # box [2.5, 3.5] x [1.5, 2.5] x [0, 2]
    r = make_renderer("raycast", scene, threads=1)
    boxes = object_boxes(scene.vertices, scene.faces)
    radius = 0.15
    for gap in (0.05, 0.14, 0.15 + SWEEP_STEP_M / 2 + 1e-6, 0.3):
        p0 = np.array([2.0, 1.5 - gap, 1.0])
        p1 = p0 + np.array([2.0, 0.0, 0.0])  # along the box's face y = 1.5
        swept = Collider.for_start(r, boxes, p0, "contact", 0.0, radius)
        point = Collider.for_start(r, boxes, p0, "contact", 0.0)
        assert swept.check(p0, p1)[1] is (gap < radius), gap
        assert point.check(p0, p1) == (False, False)  # the segment never meets the box
        # the box grown by the radius is what the box rule tests
        assert swept.check(p0, p1)[0] is (gap <= radius), gap
    # a sweep toward the face stops being clear a radius before it
    p0 = np.array([1.0, 2.0, 1.0])
    swept = Collider.for_start(r, boxes, p0, "contact", 0.0, radius)
    assert not swept.check(p0, np.array([2.5 - radius - SWEEP_STEP_M, 2.0, 1.0]))[1]
    assert swept.check(p0, np.array([2.5 - radius + 0.01, 2.0, 1.0]))[1]
    # a move of no length (a turn in place) never touches: the body is where it is
    assert swept.check(p0, p0) == (False, False)


def test_moves_checked_together_are_answered_as_alone():
    scene = _room_with_rotated_box()
    r = make_renderer("raycast", scene, threads=1)
    boxes = object_boxes(scene.vertices, scene.faces)
    rng = np.random.default_rng(4)
    p0 = np.array([1.0, 1.0, 1.0])
    ends = p0 + rng.uniform(-1.0, 3.0, (24, 3)) * [1.0, 1.0, 0.3]
    ends[3] = p0  # a turn in place among them
    for radius in (0.0, 0.12):
        col = Collider.for_start(r, boxes, p0, "bbox", 0.0, radius)
        bbox, contact = col.check_many(p0, ends)
        alone = [col.check(p0, e) for e in ends]
        assert [(bool(a), bool(b)) for a, b in zip(bbox, contact, strict=True)] == alone
        assert contact.any() and not contact.all()
