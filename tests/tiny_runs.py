"""Tiny runs for the executor, resume and cluster tests: fast, and independent of the
procedural generator and the label stage (two imported box rooms, labels off)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import trimesh
from conftest import box_room, room_with_box

from datafactory.io.shard import checksum_problems, read_manifest, shard_paths

VENV_BIN = Path(sys.executable).parent


def write_manifest(
    folder: Path, shards: int = 4, samples: int = 2, seed: int = 3, name: str = "tiny.toml"
) -> Path:
    """A manifest of ``shards`` x ``samples`` 64x48 captures in two small rooms."""
    folder.mkdir(parents=True, exist_ok=True)
    for fname, scene in (
        ("room-a.ply", box_room((4.0, 3.0, 2.5))),
        ("room-b.ply", room_with_box()),
    ):
        if not (folder / fname).exists():
            trimesh.Trimesh(scene.vertices, scene.faces, process=False).export(folder / fname)
    path = folder / name
    path.write_text(f"""
[run]
name = "tiny"
seed = {seed}
shards = {shards}
samples_per_shard = {samples}

[scenes]
files = ["room-a.ply", "room-b.ply"]

[camera]
width = 64
height = 48

[poses]
clearance_m = 0.2

[labels]
enabled = false
""")
    return path


def checksums(out: Path) -> dict[int, dict[str, str]]:
    """``{shard id: {array: checksum}}`` from the shard manifests present in ``out``."""
    got = {}
    for mpath in sorted((Path(out) / "shards").glob("shard-*.manifest.json")):
        rec = json.loads(mpath.read_text())
        got[rec["shard_id"]] = {k: v["checksum"] for k, v in rec["arrays"].items()}
    return got


def assert_nothing_falsely_complete(out: Path, n_shards: int) -> int:
    """Every shard manifest present verifies; ``dataset.json`` only once all are. Returns
    the number of complete shards."""
    complete = 0
    for sid in range(n_shards):
        zpath, mpath = shard_paths(Path(out) / "shards", sid)
        rec = read_manifest(mpath)
        if rec is not None:
            assert checksum_problems(zpath, rec) == [], f"shard {sid} has a manifest but is bad"
            complete += 1
    if (Path(out) / "dataset.json").exists():
        assert complete == n_shards, "dataset.json written before every shard was complete"
    return complete


def datafactory_cmd(*args: str) -> list[str]:
    return [str(VENV_BIN / "datafactory"), *args]


def quiet_env(**extra: str) -> dict[str, str]:
    env = dict(os.environ, CI="1", NO_COLOR="1", TERM="dumb")
    env.update(extra)
    return env


def wait_for(
    cond, timeout_s: float, what: str, proc: subprocess.Popen | None = None, poll_s: float = 0.02
):
    """Poll ``cond()`` until truthy; fail after ``timeout_s`` (or if ``proc`` exits first)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        if proc is not None and proc.poll() is not None:
            got = cond()
            if got:
                return got
            raise AssertionError(f"process exited (rc {proc.returncode}) before {what}")
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def stop(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM this process (by pid), then SIGKILL if it lingers; always reaps it."""
    if proc.poll() is None:
        try:
            os.kill(proc.pid, signal.SIGTERM)
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=timeout_s)
        except ProcessLookupError:
            pass
    proc.wait(timeout=timeout_s)
