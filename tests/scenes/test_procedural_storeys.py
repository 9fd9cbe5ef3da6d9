"""Opt-in procedural knobs: storeys joined by stairs, double-height rooms, home furniture,
photographic materials. At their defaults the scenes are the first release's, byte for
byte."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from datafactory.camera import Intrinsics, Pose, rotation_from_ypr
from datafactory.errors import ManifestError
from datafactory.manifest import parse_manifest
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.materials import min_delta_e_to_red
from datafactory.scenes.mesh import PHOTO_PATTERNS
from datafactory.scenes.procedural import (
    MIN_GOING_M,
    STEP_RISE_M,
    ProceduralConfig,
    generate_scene,
)
from datafactory.stages.poses import sample_poses

FIRST_RELEASE_SHA256 = "3ea429e5241e98081ef6688766148b1ddca13f2e02bed94044e1c5a98804cef7"
"""Seeds 0-2 of a 2 x 2 floor plan, every array, made by the first release's generator."""


def _digest(cfg: ProceduralConfig) -> str:
    h = hashlib.sha256()
    for seed in range(3):
        s = generate_scene(cfg, np.random.default_rng(seed))
        m = s.materials
        for a in (s.vertices, s.faces, s.face_material, m.color_a, m.color_b, m.pattern):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(m.scale_m.tobytes())
        h.update(m.seed.tobytes())
    return h.hexdigest()


def test_the_new_knobs_at_their_defaults_make_the_first_release_scenes():
    assert _digest(ProceduralConfig(rooms_x=2, rooms_y=2)) == FIRST_RELEASE_SHA256
    explicit = ProceduralConfig(
        rooms_x=2,
        rooms_y=2,
        storeys=(1, 1),
        atrium_probability=0.0,
        furniture_set="basic",
        photo_texture_probability=0.0,
    )
    assert _digest(explicit) == FIRST_RELEASE_SHA256


CFG3 = ProceduralConfig(rooms_x=2, rooms_y=2, storeys=(3, 3))


@pytest.fixture(scope="module")
def three_storeys():
    return generate_scene(CFG3, np.random.default_rng(21))


def test_storeys_stack_and_stairs_are_walkable(three_storeys):
    s = three_storeys
    info = s.info
    pitch = info["storey_pitch_m"]
    assert info["storeys"] == 3 and len(info["stairs"]) == 2
    assert s.bounds[1, 2] == pytest.approx(2 * pitch + (pitch - 0.1) + 0.15, abs=1e-9)
    for st in info["stairs"]:
        assert st["rise_m"] <= STEP_RISE_M + 1e-9 and st["going_m"] >= MIN_GOING_M
        assert st["rise_m"] * st["steps"] == pytest.approx(pitch)


def test_each_stair_opens_into_the_storey_above(three_storeys):
    """From the stair's steps under the opening, straight up passes the slab and meets the
    next storey's ceiling."""
    s = three_storeys
    r = RaycastRenderer(s)
    pitch = s.info["storey_pitch_m"]
    h = pitch - 0.1  # floor to ceiling
    up, down = np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, -1.0]])
    for st in s.info["stairs"]:
        base = st["storey"] * pitch
        x0, y0, x1, y1 = st["opening"]
        for f in (0.2, 0.5, 0.8):  # along the opening
            p = np.array([[x0 + f * (x1 - x0), y0 + 0.5 * (y1 - y0), base + pitch - 0.2]])
            top = p[0, 2] - r.cast(p, down).t_m[0]  # the step under it
            assert base + 0.3 * pitch < top < base + pitch + 1e-6
            t = r.cast(p * [1, 1, 0] + [0, 0, top + 0.05], up).t_m[0]
            assert top + 0.05 + t == pytest.approx(base + pitch + h, abs=1e-4)
        if st["storey"] > 0:  # never standing over the opening of the stair below
            lower = s.info["stairs"][st["storey"] - 1]
            if lower["room"] == st["room"]:
                a, b = st["footprint"], lower["opening"]
                assert a[2] <= b[0] or b[2] <= a[0] or a[3] <= b[1] or b[3] <= a[1]


def test_poses_are_found_on_every_storey(three_storeys):
    s = three_storeys
    r = RaycastRenderer(s)
    draws = sample_poses(r, s.bounds, parse_manifest({}).poses, 60, np.random.default_rng(3))
    storey = np.floor(draws.poses[:, 2, 3] / s.info["storey_pitch_m"]).astype(int)
    assert set(storey.tolist()) == {0, 1, 2}


def test_double_height_rooms_have_no_slab_between_storeys():
    cfg = ProceduralConfig(rooms_x=2, rooms_y=2, storeys=(2, 2), atrium_probability=1.0)
    s = generate_scene(cfg, np.random.default_rng(5))
    atria = s.info["double_height_rooms"][0]
    assert atria  # every room but the stair's
    from datafactory.scenes.procedural import generate_layout

    layout = generate_layout(cfg, np.random.default_rng(5))
    r = RaycastRenderer(s)
    pitch = s.info["storey_pitch_m"]
    for k in atria:
        room = layout.rooms[k]
        cx, cy = room.centre  # the centre is kept free of furniture
        t = r.cast(np.array([[cx, cy, 0.3]]), np.array([[0.0, 0.0, 1.0]])).t_m[0]
        assert t == pytest.approx(pitch + (pitch - 0.1) - 0.3, abs=1e-4)  # up to the top ceiling


def test_home_furniture_is_placed_deterministically_and_far_from_red():
    cfg = ProceduralConfig(rooms_x=2, rooms_y=2, furniture_set="home", furniture_per_room=(6, 9))
    a = generate_scene(cfg, np.random.default_rng(9))
    b = generate_scene(cfg, np.random.default_rng(9))
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    basic = generate_scene(
        ProceduralConfig(rooms_x=2, rooms_y=2, furniture_per_room=(6, 9)), np.random.default_rng(9)
    )
    assert len(a.faces) != len(basic.faces)
    m = a.materials
    assert (min_delta_e_to_red(m.color_a, m.color_b) > 70.0).all()


def test_photo_materials_are_filtered_photographs_far_from_red(tiny_intr):
    cfg = ProceduralConfig(rooms_x=1, rooms_y=1, photo_texture_probability=1.0)
    s = generate_scene(cfg, np.random.default_rng(2))
    photo = np.isin(s.materials.pattern, [int(p) for p in PHOTO_PATTERNS])
    assert photo.sum() >= 3  # the room's wall, floor and ceiling (and the shell's wall)
    r = RaycastRenderer(s, texture_cone_rad=1.0 / tiny_intr.fx)
    room = s.bounds
    T = np.eye(4)
    T[:3, :3] = rotation_from_ypr(0.3, -0.4, 0.0)
    T[:3, 3] = (room[0] + room[1]) / 2
    f = r.render(tiny_intr, Pose(T))
    hit = f.depth_m > 0
    assert hit.all() and f.rgb.reshape(-1, 3).std(axis=0).max() > 5  # textured, not flat
    a = generate_scene(cfg, np.random.default_rng(2))
    assert np.array_equal(
        r.render(tiny_intr, Pose(T)).rgb,
        RaycastRenderer(a, texture_cone_rad=1.0 / tiny_intr.fx).render(tiny_intr, Pose(T)).rgb,
    )


def test_fast_paint_labels_equal_the_reference_with_photo_materials():
    from datafactory.labels import LabelConfig, label_sample
    from datafactory.stages.capture import capture

    cfg = ProceduralConfig(rooms_x=2, rooms_y=1, photo_texture_probability=1.0)
    s = generate_scene(cfg, np.random.default_rng(4))
    intr = Intrinsics.from_fov(96, 72, 90.0)
    r = RaycastRenderer(s, threads=1, texture_cone_rad=1.0 / intr.fx)
    man = parse_manifest({})
    cap = capture(r, intr, sample_poses(r, s.bounds, man.poses, 2, np.random.default_rng(1)).poses)
    lab = LabelConfig.of(man)
    for i in range(2):
        ref = label_sample(r, intr, cap.depth_m[i], cap.pose[i], lab, reference=True)
        fast = label_sample(r, intr, cap.depth_m[i], cap.pose[i], lab)
        np.testing.assert_array_equal(ref.unseen_count, fast.unseen_count)
        np.testing.assert_array_equal(ref.goto, fast.goto)
        np.testing.assert_array_equal(ref.lookat, fast.lookat)


def test_a_stair_needs_room_and_storeys_need_an_order():
    with pytest.raises(ManifestError, match="too small for a stair"):
        parse_manifest(
            {
                "scenes": {
                    "procedural": {"storeys": [2, 2], "stair_width_m": 2.0, "room_size_m": [3.5, 4]}
                }
            }
        )
    with pytest.raises(ManifestError, match="storeys"):
        parse_manifest({"scenes": {"procedural": {"storeys": [3, 2]}}})
