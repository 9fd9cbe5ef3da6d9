"""Resume: a rerun skips good shards and redoes partial ones; --force; a changed manifest
is refused; a second concurrent run is refused; a driver SIGKILLed anywhere leaves
nothing that looks complete but isn't, and the next run completes the same dataset."""

from __future__ import annotations

import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from tiny_runs import (
    assert_nothing_falsely_complete,
    checksums,
    datafactory_cmd,
    quiet_env,
    stop,
    wait_for,
    write_manifest,
)
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.io.shard import shard_paths
from datafactory.manifest import load_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

runner = CliRunner()


def cli_run(man: Path, out: Path, *extra: str):
    return runner.invoke(
        app,
        ["run", str(man), "--out", str(out), "--workers", "0", *extra],
        env={"CI": "1", "NO_COLOR": "1"},
    )


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> tuple[Path, dict]:
    """A 10-shard manifest and the checksums of its uninterrupted run."""
    tmp = tmp_path_factory.mktemp("resume")
    man = write_manifest(tmp, shards=10, samples=2)
    run_dataset(load_manifest(man), tmp / "ref", workers=0, progress_factory=QuietProgress)
    return man, checksums(tmp / "ref")


def test_rerun_skips_good_shards_and_redoes_partial_ones(tmp_path):
    man = write_manifest(tmp_path, shards=4, samples=2)
    out = tmp_path / "out"
    res = cli_run(man, out)
    assert res.exit_code == 0, res.output
    ref = checksums(out)
    assert "4 shards made, 0 kept" in res.stdout

    res = cli_run(man, out)
    assert res.exit_code == 0 and "0 shards made, 4 kept" in res.stdout

    shards = out / "shards"
    shard_paths(shards, 1)[1].unlink()  # a group without its manifest (killed before it)
    chunk = shard_paths(shards, 2)[0] / "rgb" / "c" / "0"
    chunk_files = [p for p in chunk.rglob("*") if p.is_file()] if chunk.is_dir() else [chunk]
    chunk_files[0].write_bytes(b"\0" * 16)  # a corrupt chunk: the checksum fails
    shutil.rmtree(shard_paths(shards, 3)[0])  # a manifest without its group
    stale = shards / ".shard-00000.zarr.tmp-123-abcdef12"  # an interrupted write
    stale.mkdir()

    res = cli_run(man, out)
    assert res.exit_code == 0, res.output
    assert "3 shards made, 1 kept" in res.stdout
    assert not stale.exists()
    assert checksums(out) == ref
    assert assert_nothing_falsely_complete(out, 4) == 4


def test_force_regenerates_everything(tmp_path):
    man = write_manifest(tmp_path, shards=2, samples=1)
    out = tmp_path / "out"
    assert cli_run(man, out).exit_code == 0
    ref = checksums(out)
    res = cli_run(man, out, "--force")
    assert res.exit_code == 0 and "2 shards made, 0 kept" in res.stdout
    assert checksums(out) == ref


def test_a_changed_manifest_is_refused_unless_forced(tmp_path):
    out = tmp_path / "out"
    assert cli_run(write_manifest(tmp_path, shards=2, samples=1), out).exit_code == 0
    other = write_manifest(tmp_path, shards=2, samples=1, seed=4, name="other.toml")
    res = cli_run(other, out)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "another manifest" in lines[0]
    assert "--force" in lines[0]
    assert "run.seed: 3 (that OUT) -> 4" in lines[0]  # it names what differs
    res = cli_run(other, out, "--force")
    assert res.exit_code == 0 and "2 shards made, 0 kept" in res.stdout
    assert assert_nothing_falsely_complete(out, 2) == 2


def test_a_second_concurrent_run_on_the_same_out_is_refused(tmp_path):
    man = write_manifest(tmp_path, shards=2, samples=1)
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time\nfrom datafactory.io.lock import RunLock\n"
            f"with RunLock({str(out)!r}):\n    print('locked', flush=True)\n    time.sleep(60)\n",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        res = cli_run(man, out)
        assert res.exit_code == 2
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "another run is writing here" in lines[0]
        assert f"pid {holder.pid}" in lines[0]
        assert not (out / "shards").exists()
    finally:
        stop(holder)
    assert cli_run(man, out).exit_code == 0  # the lock died with its holder


def _kill_points() -> list[tuple[str, str, float]]:
    rnd = random.Random(5)  # "random" small delays, the same on every run of the suite
    return [
        ("0", "manifests", 1),
        ("0", "manifests", 6),
        ("0", "delay", rnd.uniform(0.3, 2.5)),
        ("2", "manifests", 1),
        ("2", "delay", rnd.uniform(1.0, 4.0)),
    ]


@pytest.mark.parametrize(("workers", "when", "at"), _kill_points())
def test_a_driver_sigkilled_mid_run_is_finished_by_the_next_run(made, tmp_path, workers, when, at):
    man, ref = made
    out = tmp_path / "out"
    n = len(ref)
    proc = subprocess.Popen(
        datafactory_cmd("run", str(man), "--out", str(out), "--workers", workers),
        env=quiet_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    children: list[psutil.Process] = []
    try:
        if when == "manifests":
            wait_for(
                lambda: len(list(out.glob("shards/*.manifest.json"))) >= at,
                60,
                f"{at} shard manifest(s)",
                proc,
            )
        else:
            time.sleep(at)
        try:
            children = psutil.Process(proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            pass
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        # The cluster's processes go with their driver; none may keep writing into OUT.
        _, alive = psutil.wait_procs(children, timeout=15)
        assert not alive, f"left running after the driver died: {[p.pid for p in alive]}"
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        for p in children:
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass
    done = assert_nothing_falsely_complete(out, n) if out.exists() else 0

    res = cli_run(man, out)
    assert res.exit_code == 0, res.output
    assert f"{n - done} shards made, {done} kept" in res.stdout
    assert checksums(out) == ref
    assert assert_nothing_falsely_complete(out, n) == n
