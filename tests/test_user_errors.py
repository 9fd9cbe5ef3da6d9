"""A user mistake gets one line and exit code 2, with nothing written; a kill leaves nothing
behind after the next run; the index never lists an incomplete shard; verify isolates a
garbled shard manifest."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from tiny_runs import checksums, write_manifest
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.io.shard import shard_paths

runner = CliRunner()


def cli(*args: str):
    return runner.invoke(app, list(args), env={"CI": "1", "NO_COLOR": "1"})


def one_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert "Traceback" not in res.output
    return lines[0]


@pytest.mark.parametrize(
    "blob",
    [
        "[run]\nname = 'café'\n".encode("latin-1"),
        "[run]\nseed = 1\n".encode("utf-16"),
        os.urandom(64) + b"\xff",
    ],
    ids=["latin-1", "utf-16", "garbage"],
)
def test_a_manifest_that_is_not_utf8_is_one_line(tmp_path, blob):
    m = tmp_path / "m.toml"
    m.write_bytes(blob)
    line = one_line(cli("validate", str(m)))
    assert str(m) in line and ("UTF-8" in line or "TOML" in line)


@pytest.mark.parametrize(
    ("toml", "key", "what"),
    [
        ("[scenes.procedural]\nroom_size_m = [inf, inf]\n", "room_size_m", "finite"),
        ("[labels]\nstep_m = inf\n", "[labels].step_m", "finite"),
        ("[poses]\nclearance_m = inf\n", "[poses].clearance_m", "finite"),
        ("[labels]\ndelta_e_threshold = inf\n", "delta_e_threshold", "finite"),
        ("[labels]\npaint_tolerance_m = nan\n", "paint_tolerance_m", "finite"),
        ('[run]\nshards = "1"\n', "[run].shards", "valid integer"),
        ("[run]\nseed = true\n", "[run].seed", "valid integer"),
        ('[labels]\nenabled = "yes"\n', "[labels].enabled", "valid boolean"),
        ("[labels]\nkx = 1000000\n", "[labels].kx", "less than or equal to 32"),
        ("[scenes.procedural]\nrooms_x = 1000000\n", "rooms_x", "less than or equal to 32"),
        (
            "[run]\nsamples_per_shard = 1000000000000\n",
            "samples_per_shard",
            "less than or equal to 100000",
        ),
        ("[camera]\nwidth = 1000000\n", "[camera].width", "less than or equal to 4096"),
    ],
)
def test_values_the_code_cannot_use_are_refused_by_validate(tmp_path, toml, key, what):
    m = tmp_path / "m.toml"
    m.write_text(toml)
    res = cli("validate", str(m))
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines and all(ln.startswith(f"error: {m}: ") for ln in lines), res.stderr
    assert key in lines[0] and what in lines[0], lines[0]


def test_negative_workers_are_refused(tmp_path):
    man = write_manifest(tmp_path, shards=1, samples=1)
    res = cli("run", str(man), "--out", str(tmp_path / "o"), "--workers", "-1")
    assert res.exit_code == 2 and "--workers" in res.output
    assert not (tmp_path / "o").exists()


BAD_SCENES = {
    "text.obj": b"hello world\n",
    "empty.ply": b"",
    "garbage.glb": b"glTF" + bytes(range(200)),
    "points.ply": b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    b"property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n",
    "badface.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n",
    "nan.obj": b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n",
    # loads, but no camera fits: refused before OUT is made, not after the shards start
    "triangle.obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "open-box.obj": b"v 0 0 0\nv 4 0 0\nv 4 4 0\nv 0 4 0\nv 0 0 3\nv 4 0 3\nv 4 4 3\nv 0 4 3\n"
    b"f 1 2 3\nf 1 3 4\nf 1 5 6\nf 1 6 2\nf 2 6 7\nf 2 7 3\n",
}


@pytest.mark.parametrize("name", sorted(BAD_SCENES))
def test_a_bad_scene_file_is_named_by_validate_and_run_writes_nothing(tmp_path, name):
    (tmp_path / name).write_bytes(BAD_SCENES[name])
    m = tmp_path / "m.toml"
    m.write_text(f"[scenes]\nfiles = [{name!r}]\n[camera]\nwidth = 64\nheight = 48\n")
    line = one_line(cli("validate", str(m)))
    assert name in line
    if name == "nan.obj":
        assert "not finite" in line and "vertex 1" in line
    if name == "triangle.obj":
        assert "no room for a camera" in line
    if name == "open-box.obj":
        assert "no free camera position" in line
    out = tmp_path / "out"
    assert name in one_line(cli("run", str(m), "--out", str(out), "--workers", "0"))
    assert not out.exists()


def _room_obj(size: tuple[float, float, float] = (4.0, 4.0, 3.0)) -> str:
    """A closed box room as OBJ text, its faces wound to face in (a usable scene)."""
    import trimesh

    box = trimesh.creation.box(extents=size)
    v = box.vertices + np.asarray(size) / 2
    lines = [f"v {x} {y} {z}" for x, y, z in v]
    lines += [f"f {a + 1} {c + 1} {b + 1}" for a, b, c in box.faces]  # reversed: inwards
    return "\n".join(lines) + "\n"


ROOM_OBJ = _room_obj()


def test_a_scene_path_outside_the_manifest_folder_and_working_directory_is_refused(
    tmp_path, monkeypatch
):
    inside = tmp_path / "project"
    inside.mkdir()
    monkeypatch.chdir(inside)
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "a.obj").write_text(ROOM_OBJ)
    m = inside / "m.toml"
    m.write_text("[scenes]\nfiles = ['../elsewhere/a.obj']\n")
    line = one_line(cli("validate", str(m)))
    assert "outside the manifest's folder" in line and "allow_outside_paths" in line
    m.write_text("[scenes]\nfiles = ['../elsewhere/a.obj']\nallow_outside_paths = true\n")
    assert cli("validate", str(m)).exit_code == 0


def test_the_default_of_a_new_setting_leaves_the_hash_alone():
    from datafactory.manifest import parse_manifest

    assert (
        parse_manifest({}).hash()
        == parse_manifest({"scenes": {"allow_outside_paths": False}}).hash()
    )
    assert (
        parse_manifest({}).hash()
        != parse_manifest({"scenes": {"allow_outside_paths": True}}).hash()
    )


def test_an_out_on_a_read_only_folder_is_one_line(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes through read-only permissions")
    man = write_manifest(tmp_path, shards=1, samples=1)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        one_line(cli("run", str(man), "--out", str(ro / "out"), "--workers", "0"))
    finally:
        ro.chmod(0o700)


def test_a_rerun_removes_what_a_kill_left_and_remakes_a_missing_ply(tmp_path):
    man = write_manifest(tmp_path, shards=2, samples=1)
    out = tmp_path / "out"
    assert cli("run", str(man), "--out", str(out), "--workers", "0").exit_code == 0
    (out / "report").mkdir(exist_ok=True)
    left = [
        out / ".dataset.json.tmp-1-abcdef12",
        out / ".run.json.tmp-1-abcdef12",
        out / "report" / ".index.html.tmp-1-abcdef12",
        out / "scenes" / "scene-00000.tmp.ply",
        out / "scenes" / "scene-00001.npz.tmp.npz",
    ]
    for p in left:
        p.write_text("half")
    (out / "scenes" / "scene-00001.ply").unlink()  # killed between the .npz and the .ply
    assert cli("run", str(man), "--out", str(out), "--workers", "0").exit_code == 0
    assert [p for p in left if p.exists()] == []
    assert (out / "scenes" / "scene-00001.ply").stat().st_size > 0


def test_the_index_never_lists_a_shard_being_made_again(tmp_path, monkeypatch):
    """A damaged shard is made again; if that redo dies, the index does not list it."""
    import datafactory.run as run_mod
    from datafactory.errors import ShardError
    from datafactory.manifest import load_manifest
    from datafactory.progress import QuietProgress

    man = write_manifest(tmp_path, shards=3, samples=1)
    out = tmp_path / "out"
    run_mod.run_dataset(load_manifest(man), out, workers=0, progress_factory=QuietProgress)
    zpath, _ = shard_paths(out / "shards", 1)
    chunk = next(p for p in (zpath / "rgb").rglob("*") if p.is_file() and p.name != "zarr.json")
    chunk.write_bytes(b"\0" * 16)  # damaged: the checksum fails, so the run redoes it

    def dies(plan, shard_id, progress=None):
        raise ShardError("killed mid-redo")

    monkeypatch.setattr(run_mod, "make_shard", dies)
    with pytest.raises(ShardError):
        run_mod.run_dataset(load_manifest(man), out, workers=0, progress_factory=QuietProgress)
    listed = [s["shard_id"] for s in json.loads((out / "dataset.json").read_text())["shards"]]
    assert listed == [0, 2]


def test_verify_isolates_a_garbled_shard_manifest_and_run_remakes_it(tmp_path):
    man = write_manifest(tmp_path, shards=3, samples=1)
    out = tmp_path / "out"
    assert cli("run", str(man), "--out", str(out), "--workers", "0").exit_code == 0
    ref = checksums(out)
    mpath = shard_paths(out / "shards", 0)[1]
    mpath.write_text(mpath.read_text()[:40])  # truncated
    res = cli("verify", str(out))
    assert res.exit_code == 1, res.output
    assert "shard-00000.zarr: BAD" in res.output and "2 of 3 shards good" in res.output
    res = cli("run", str(man), "--out", str(out), "--workers", "0")
    assert res.exit_code == 0 and "1 shards made, 2 kept" in res.stdout
    assert checksums(out) == ref


def test_a_read_only_filesystem_is_one_line(tmp_path, monkeypatch):
    """As root the permission test above cannot fail a write; a read-only filesystem can be
    simulated where the run first writes (its run state)."""
    import errno

    import datafactory.run as run_mod

    def read_only(man, out, man_hash=None):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(out.state_path))

    monkeypatch.setattr(run_mod, "write_run_state", read_only)
    man = write_manifest(tmp_path, shards=1, samples=1)
    res = cli("run", str(man), "--out", str(tmp_path / "out"), "--workers", "0")
    assert res.exit_code == 2 and "Traceback" not in res.output
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error: ")]
    assert len(errors) == 1 and "Read-only file system" in errors[0] and "run.json" in errors[0]


def test_a_run_too_big_for_memory_is_refused_before_it_starts(tmp_path):
    m = tmp_path / "m.toml"
    m.write_text("[run]\nsamples_per_shard = 10000\n[camera]\nwidth = 2048\nheight = 2048\n")
    out = tmp_path / "out"
    line = one_line(cli("run", str(m), "--out", str(out), "--workers", "2"))
    assert "[run].samples_per_shard = 10000" in line and "GiB" in line and "available" in line
    assert not out.exists()
    res = cli("validate", str(m))
    assert res.exit_code == 0 and "GiB of memory per worker" in res.stdout
