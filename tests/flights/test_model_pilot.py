"""A model pilot tests its Goto on the depth it reads itself (``[flights]
model_checks_moves``): the labeller's rule, the fallback to its deepest pixel, blocked
where that fails too; the network's pixels as they come without the check."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Intrinsics
from datafactory.flights.motion import Command
from datafactory.flights.policies import DepthCheck, ModelPilot, Observation

INTR = Intrinsics.from_fov(16, 12, 90.0)


class Model:
    """A fake ModelPolicy: a fixed Goto and Lookat, a fixed depth, a head that never fires."""

    def __init__(self, goto: tuple[float, float], depth: np.ndarray, blocked: bool = False):
        self.goto, self.depth, self.fires = np.array(goto, np.float32), depth, blocked

    def act(self, obs):
        return self.goto, self.goto + 1

    def blocked(self, obs):
        return self.fires

    def depth_m(self, obs):
        return self.depth

    has_candidate_head = True

    def best_candidate(self, obs):
        return np.array([13.5, 1.5], np.float32)  # the top right cell of a 3 x 3 grid


def _obs() -> Observation:
    # the depth camera's image says nothing near: the pilot must read the model's own depth
    far = np.full(INTR.shape, 9.0, np.float32)
    return Observation(np.zeros((*INTR.shape, 3), np.uint8), far, np.eye(4), INTR, 0)


CHECK = DepthCheck(step_m=1.0, clearance_m=0.3, level=False)


def test_a_move_its_own_depth_clears_is_flown_as_the_network_gave_it():
    depth = np.full(INTR.shape, 1.31, np.float32)  # just past step + clearance
    cmd = ModelPilot(Model((3.0, 4.0), depth), CHECK).command(_obs())
    np.testing.assert_array_equal(cmd.goto_px, [3.0, 4.0])
    np.testing.assert_array_equal(cmd.lookat_px, [4.0, 5.0])
    assert not cmd.blocked


def test_a_move_into_a_predicted_wall_goes_to_the_deepest_pixel_instead():
    depth = np.full(INTR.shape, 0.8, np.float32)
    depth[2, 13] = 4.0  # one deep pixel: row 2, column 13
    cmd = ModelPilot(Model((3.0, 4.0), depth), CHECK).command(_obs())
    np.testing.assert_array_equal(cmd.goto_px, [13.0, 2.0])
    np.testing.assert_array_equal(cmd.lookat_px, [13.0, 2.0])
    assert not cmd.blocked
    # in 2D the fallback stays on the centre row, where the level flight goes
    level = DepthCheck(1.0, 0.3, level=True)
    depth[5:7, 1] = 3.0
    cmd = ModelPilot(Model((3.0, 4.0), depth), level).command(_obs())
    assert cmd.goto_px[1] == INTR.cy and cmd.goto_px[0] == 1.0


def test_all_of_the_predicted_view_within_a_step_is_blocked_and_unchecked_flies_it():
    near = np.full(INTR.shape, 0.5, np.float32)
    cmd = ModelPilot(Model((3.0, 4.0), near), CHECK).command(_obs())
    assert cmd.blocked
    raw = ModelPilot(Model((3.0, 4.0), near), None).command(_obs())
    np.testing.assert_array_equal(raw.goto_px, [3.0, 4.0])
    assert not raw.blocked
    # a head that fires is blocked whatever the depth says
    fired = ModelPilot(Model((3.0, 4.0), np.full(INTR.shape, 9.0), True), CHECK)
    assert fired.command(_obs()).blocked


def test_the_setting_gives_model_pilots_the_check(monkeypatch):
    import datafactory.flights.policies as pol
    from datafactory.manifest import parse_manifest

    near = np.full(INTR.shape, 0.5, np.float32)
    monkeypatch.setattr(pol, "load_model", lambda name: Model((3.0, 4.0), near))
    rng = np.random.default_rng(0)
    for on, mode in ((True, "3d"), (True, "2d"), (False, "3d")):
        man = parse_manifest({"flights": {"model_checks_moves": on}})
        pilot = pol.make_policy("model:/x.pt", man, None, rng, mode)  # type: ignore[arg-type]
        assert isinstance(pilot, ModelPilot)
        if on:
            assert pilot.check == DepthCheck(1.0, man.poses.clearance_m, level=mode == "2d")
        assert pilot.command(_obs()).blocked is on
    # a margin asks that much more of the model's own depth: 1.5 m clears 1 + 0.3, not + 0.5
    mid = np.full(INTR.shape, 1.5, np.float32)
    monkeypatch.setattr(pol, "load_model", lambda name: Model((3.0, 4.0), mid))
    for margin, blocked in ((0.0, False), (0.5, True)):
        flights = {"model_checks_moves": True, "model_check_margin_m": margin}
        man = parse_manifest({"flights": flights})
        pilot = pol.make_policy("model:/x.pt", man, None, rng, "3d")  # type: ignore[arg-type]
        assert isinstance(pilot, ModelPilot) and pilot.check is not None
        assert pilot.check.clearance_m == pytest.approx(man.poses.clearance_m + margin)
        assert pilot.command(_obs()).blocked is blocked


def test_best_candidate_flies_the_candidate_heads_move_and_keeps_the_regressed_lookat(
    monkeypatch,
):
    import pytest

    import datafactory.flights.policies as pol
    from datafactory.manifest import parse_manifest

    far = np.full(INTR.shape, 9.0, np.float32)
    cmd = ModelPilot(Model((3.0, 4.0), far), None, best_candidate=True).command(_obs())
    np.testing.assert_array_equal(cmd.goto_px, [13.5, 1.5])
    np.testing.assert_array_equal(cmd.lookat_px, [4.0, 5.0])
    model = Model((3.0, 4.0), far)
    monkeypatch.setattr(pol, "load_model", lambda name: model)
    man = parse_manifest({"flights": {"model_goto": "best_candidate"}})
    pilot = pol.make_policy("model:/x.pt", man, None, np.random.default_rng(0))  # type: ignore[arg-type]
    assert isinstance(pilot, ModelPilot) and pilot.best
    model.has_candidate_head = False  # a model trained without the head: one clear line
    with pytest.raises(pol.PolicyError, match="candidate_weight"):
        pol.make_policy("model:/x.pt", man, None, np.random.default_rng(0))  # type: ignore[arg-type]


def test_a_swept_check_turns_away_from_a_ceiling_the_one_pixel_rule_flies_under():
    from datafactory.camera import pixel_rays

    r = pixel_rays(INTR)
    up = r[..., 1] < 0
    depth = np.where(up, -0.2 / np.where(up, r[..., 1], -1.0), 9.0 / r[..., 2])
    depth = np.minimum(depth, 9.0 / r[..., 2]).astype(np.float32)  # a ceiling 0.2 m up
    centre = (7.5, 5.5)
    one_pixel = ModelPilot(Model(centre, depth), CHECK).command(_obs())
    np.testing.assert_array_equal(one_pixel.goto_px, centre)
    swept = DepthCheck(1.0, 0.3, level=False, radius_m=0.3)
    cmd = ModelPilot(Model(centre, depth), swept).command(_obs())
    assert not np.array_equal(cmd.goto_px, centre)  # the fallback, or blocked
    assert cmd.blocked or swept.clear(depth, cmd.goto_px, INTR, _pose())
    # a radius of 0 is the one-pixel rule exactly
    assert DepthCheck(1.0, 0.3, False, 0.0).clear(depth, np.array(centre), INTR, _pose())


def _pose():
    from datafactory.camera import Pose

    return Pose(np.eye(4))


def test_a_blocked_model_turns_toward_the_side_its_own_depth_puts_deeper():
    from datafactory.flights.config import FlightsSection
    from datafactory.flights.fly import blocked_rule

    # the depth camera: the right half deeper; the model's own depth: the left half
    camera = np.full(INTR.shape, 1.0, np.float32)
    camera[:, 8:] = 5.0
    own = np.full(INTR.shape, 1.0, np.float32)
    own[:, :8] = 5.0
    obs = Observation(np.zeros((*INTR.shape, 3), np.uint8), camera, np.eye(4), INTR, 0)
    fc = FlightsSection()  # blocked = "turn", 90 degrees
    for check in (None, CHECK):
        cmd = ModelPilot(Model((3.0, 4.0), own, True), check).command(obs)
        assert cmd.blocked
        turn = blocked_rule(cmd, obs, fc)
        assert turn.goto_px is None and turn.yaw_rad == pytest.approx(np.pi / 2)  # left
    # a pilot that reads the depth camera (no depth of its own) turns toward its right
    plain = blocked_rule(Command(None, None, 0.0, blocked=True), obs, fc)
    assert plain.yaw_rad == pytest.approx(-np.pi / 2)
    # a predicted wall everywhere but the left edge: the check's fallback is blocked, and
    # it turns on the model's depth too
    wall = np.full(INTR.shape, 0.5, np.float32)
    wall[:, :2] = 0.9
    cmd = ModelPilot(Model((3.0, 4.0), wall), CHECK).command(obs)
    assert cmd.blocked and blocked_rule(cmd, obs, fc).yaw_rad > 0
