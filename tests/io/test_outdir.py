"""--force only ever removes what datafactory wrote into an OUT that is its own; an empty,
dangerous or foreign OUT is refused in one line before anything is written."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from tiny_runs import checksums, write_manifest
from typer.testing import CliRunner

from datafactory.cli import app

runner = CliRunner()


def cli(*args: str):
    return runner.invoke(app, list(args), env={"CI": "1", "NO_COLOR": "1"})


def one_error_line(res) -> str:
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    return lines[0]


def tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def users_folder(root: Path) -> dict[str, bytes]:
    """A folder of the user's own, with names datafactory also uses."""
    for rel in (
        "scenes/my-scan.ply",
        "report/notes.md",
        "shards/keep.txt",
        "audit/a.csv",
        "paper.tex",
    ):
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(f"mine: {rel}".encode())
    return tree(root)


@pytest.mark.parametrize("force", [False, True])
def test_a_folder_datafactory_did_not_make_is_refused_and_untouched(tmp_path, force):
    man = write_manifest(tmp_path, shards=1, samples=1)
    d = tmp_path / "d"
    before = users_folder(d)
    line = one_error_line(
        cli("run", str(man), "--out", str(d), "--workers", "0", *(["--force"] if force else []))
    )
    assert "not made by datafactory" in line
    assert ("--force never deletes" in line) == force
    assert tree(d) == before  # not even a lock file


@pytest.mark.parametrize("out", ["", "."])
def test_an_empty_or_working_directory_out_is_refused(tmp_path, out, monkeypatch):
    man = write_manifest(tmp_path, shards=1, samples=1)
    work = tmp_path / "work"
    work.mkdir()
    before = users_folder(work)
    monkeypatch.chdir(work)
    line = one_error_line(cli("run", str(man), "--out", out, "--force", "--workers", "0"))
    assert "refused" in line and "working directory" in line
    assert tree(work) == before


def test_a_parent_of_the_working_directory_is_refused(tmp_path, monkeypatch):
    man = write_manifest(tmp_path, shards=1, samples=1)
    (tmp_path / "a" / "b").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a" / "b")
    line = one_error_line(
        cli("run", str(man), "--out", str(tmp_path / "a"), "--force", "--workers", "0")
    )
    assert "one of its parents" in line


def test_an_out_that_is_a_file_or_inside_one_is_refused(tmp_path):
    man = write_manifest(tmp_path, shards=1, samples=1)
    f = tmp_path / "file"
    f.write_text("x")
    assert "is a file" in one_error_line(cli("run", str(man), "--out", str(f), "--workers", "0"))
    assert "is inside" in one_error_line(
        cli("run", str(man), "--out", str(f / "sub"), "--workers", "0")
    )
    assert f.read_text() == "x"


def test_force_on_our_out_removes_only_what_datafactory_wrote(tmp_path):
    man = write_manifest(tmp_path, shards=2, samples=1)
    out = tmp_path / "out"
    assert cli("run", str(man), "--out", str(out), "--workers", "0").exit_code == 0
    ref = checksums(out)
    mine = {
        out / "scenes" / "my-scan.ply": b"scan",
        out / "notes.txt": b"notes",
        out / "shards" / "README": b"readme",
    }
    for p, b in mine.items():
        p.write_bytes(b)
    other = write_manifest(tmp_path, shards=2, samples=1, seed=4, name="other.toml")
    res = cli("run", str(other), "--out", str(out), "--workers", "0", "--force")
    assert res.exit_code == 0, res.output
    for p, b in mine.items():
        assert p.read_bytes() == b
    assert checksums(out) != ref  # the other manifest's data replaced ours
    # and back: the first manifest's data again, bit for bit
    assert cli("run", str(man), "--out", str(out), "--workers", "0", "--force").exit_code == 0
    assert checksums(out) == ref


def test_a_run_killed_while_building_scenes_resumes(tmp_path):
    """run.json is written before the scenes, so a half-made OUT is still recognised."""
    from datafactory.io.outdir import check_out, is_ours
    from datafactory.manifest import load_manifest
    from datafactory.run import write_run_state

    man = write_manifest(tmp_path, shards=1, samples=1)
    out = tmp_path / "out"
    write_run_state(load_manifest(man), out)
    (out / "scenes").mkdir()
    (out / "scenes" / "scene-00000.tmp.ply").write_bytes(b"half")
    assert is_ours(out)
    check_out(out)  # no error
    assert cli("run", str(man), "--out", str(out), "--workers", "0").exit_code == 0


def test_a_symlink_inside_our_out_is_never_followed_by_force(tmp_path):
    man = write_manifest(tmp_path, shards=1, samples=1)
    out = tmp_path / "out"
    assert cli("run", str(man), "--out", str(out), "--workers", "0").exit_code == 0
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "x").write_text("keep")
    os.symlink(precious, out / "shards" / "shard-00009.zarr")
    other = write_manifest(tmp_path, shards=1, samples=1, seed=4, name="other.toml")
    assert cli("run", str(other), "--out", str(out), "--workers", "0", "--force").exit_code == 0
    assert (precious / "x").read_text() == "keep"
