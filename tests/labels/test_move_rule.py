"""``[labels] move_rule = "bbox"``: a candidate whose move crosses an object's bounding box
is invalid, as the test flights judge a move, though no depth shows the box; the Goto
never leads into one; the setting enters the manifest hash only away from ``depth``."""

from __future__ import annotations

import numpy as np
import trimesh
from conftest import Pattern, box_room, cam_pose, mesh_part, one_material

from datafactory.camera import Intrinsics
from datafactory.labels import label_sample
from datafactory.labels.base import LabelConfig, plan
from datafactory.manifest import Manifest
from datafactory.render import make_renderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.stages.candidates import candidate_poses
from datafactory.stages.obstacles import moves_cross_boxes, scene_boxes

INTR = Intrinsics.from_fov(64, 48, 90.0)
POSE = cam_pose([1.0, 3.0, 1.5])  # looking along +x; the image's left is +y


def _plank_scene() -> SceneMesh:
    """An 8 x 6 x 3 m room and a thin plank standing at 45 degrees, 1.45 m left of ahead
    along the left candidates' rays: its axis-aligned box reaches into their 1 m moves."""
    T = trimesh.transformations.rotation_matrix(-np.pi / 4, [0, 0, 1])
    T[:3, 3] = [2.1, 3.9, 1.5]
    plank = trimesh.creation.box(extents=(1.414, 0.05, 3.0), transform=T)
    part = mesh_part(plank, material=one_material((200, 200, 90), (150, 150, 60), Pattern.CHECKER))
    return SceneMesh.merge([box_room((8.0, 6.0, 3.0)), part], "plank", "procedural")


def _cfg(rule: str) -> LabelConfig:
    return LabelConfig.of(Manifest.model_validate({"labels": {"move_rule": rule}}))


def test_a_move_into_a_slanted_objects_box_is_invalid_under_bbox_only():
    r = make_renderer("raycast", _plank_scene(), threads=1)
    depth = r.render(INTR, POSE).depth_m
    by_depth = plan(r, depth, INTR, POSE, _cfg("depth"))
    by_box = plan(r, depth, INTR, POSE, _cfg("bbox"))
    assert by_depth.valid.all()  # every ray runs clear for step + clearance
    left = by_depth.pixels[:, 0] < INTR.cx
    np.testing.assert_array_equal(by_box.valid, ~left)
    ends = by_depth.poses[:, :3, 3]
    for k in np.flatnonzero(left):
        d = ends[k] - POSE.t
        hit = r.cast(POSE.t[None], (d / np.linalg.norm(d))[None]).t_m[0]
        assert hit > np.linalg.norm(d)  # the move touches no surface: only the box
        lo, hi = scene_boxes(r.scene)[1]  # the plank's box holds the move's end
        assert np.all(lo <= ends[k]) and np.all(ends[k] <= hi)
    assert not moves_cross_boxes(r, POSE.t, ends[~left]).any()


def test_bbox_labels_never_send_the_goto_into_a_box():
    r = make_renderer("raycast", _plank_scene(), threads=1)
    depth = r.render(INTR, POSE).depth_m
    box = label_sample(r, INTR, depth, POSE, _cfg("bbox"))
    left = plan(r, depth, INTR, POSE, _cfg("depth")).pixels[:, 0] < INTR.cx
    assert not box.blocked and not box.candidate_valid[left].any()
    assert box.unseen_count[left].sum() == 0  # an invalid candidate counts nothing
    end = candidate_poses(POSE, INTR, box.goto[None], 1.0)[0, :3, 3]
    assert not moves_cross_boxes(r, POSE.t, end[None])[0]


def test_a_view_whose_every_move_meets_a_box_is_blocked_under_bbox_only():
    """Just outside the plank's box, facing it: the rays to the right pass the plank, so
    the depth rule finds valid moves, but every 1 m move enters the box."""
    r = make_renderer("raycast", _plank_scene(), threads=1)
    pose = cam_pose([1.5, 3.9, 1.5])
    assert not moves_cross_boxes(r, pose.t, pose.t[None]).any()  # the start is outside it
    depth = r.render(INTR, pose).depth_m
    assert not label_sample(r, INTR, depth, pose, _cfg("depth")).blocked
    assert label_sample(r, INTR, depth, pose, _cfg("bbox")).blocked


def test_move_rule_enters_the_hash_only_as_bbox():
    base = Manifest.model_validate({})
    assert Manifest.model_validate({"labels": {"move_rule": "depth"}}).hash() == base.hash()
    assert Manifest.model_validate({"labels": {"move_rule": "bbox"}}).hash() != base.hash()
