"""The flight cost benchmark runs end to end on a tiny manifest (no timing asserted)."""

from __future__ import annotations

from datafactory.benchmarks.flights import measure

TINY = """
[run]
seed = 4
[scenes]
count = 1
[scenes.procedural]
rooms_x = 1
rooms_y = 2
[camera]
width = 48
height = 40
[labels]
method = "paint"
[flights]
painted_samples = 500
"""


def test_flight_bench_reports_each_policy_and_its_poses(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(TINY)
    rows = measure(path, tmp_path / "work", 1, 2, ["teacher-paint", "nbv", "forward"], ["3d"])
    assert [r["policy"] for r in rows] == ["teacher-paint", "nbv", "forward"]
    for r in rows:
        assert r["steps_measured"] >= 1 and r["step_s"] > 0 and r["cpu_s_per_step"] > 0
        assert len(r["pose_sha"]) == 1 and len(r["pose_sha"][0]) == 12


def test_the_reference_parts_fly_the_same_poses(tmp_path):
    """The benchmark's A/B: the same flights built from the testing module's reference
    voxel map, oracle scoring and paint metric give the shipping flights' poses, bit for
    bit."""
    path = tmp_path / "m.toml"
    path.write_text(TINY)
    work, names = tmp_path / "work", ["teacher-paint", "nbv"]
    fast = measure(path, work, 1, 3, names, ["3d"])
    ref = measure(path, work, 1, 3, names, ["3d"], reference=True)
    assert [r["pose_sha"] for r in ref] == [r["pose_sha"] for r in fast]
    assert all(r["steps_measured"] >= 1 for r in ref)
