"""A run to an S3-compatible object store (moto's server on 127.0.0.1): the same shards as
on a local disk, readable, verifiable, and a run killed mid-way resumes to the same
checksums."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator

import pytest
from moto_s3 import s3_endpoint
from tiny_runs import checksums, datafactory_cmd, quiet_env, write_manifest
from typer.testing import CliRunner

from datafactory.cli import app

pytest.importorskip("s3fs")
pytest.importorskip("moto.server")
runner = CliRunner()


@pytest.fixture(scope="module")
def s3() -> Iterator[dict[str, str]]:
    """An S3 endpoint with a bucket ``runs``; yields the environment that reaches it."""
    with s3_endpoint("runs") as env:
        yield env


def s3_checksums(url: str) -> dict[int, dict[str, str]]:
    """``{shard id: {array: checksum}}`` of the shard manifests under ``url``."""
    import s3fs

    fs = s3fs.S3FileSystem()
    fs.invalidate_cache()
    out = {}
    for key in sorted(fs.glob(url.removeprefix("s3://") + "/shards/shard-*.manifest.json")):
        rec = json.loads(fs.cat_file(key))
        out[rec["shard_id"]] = {k: v["checksum"] for k, v in rec["arrays"].items()}
    return out


def cli(*args: str):
    return runner.invoke(app, list(args), env={"CI": "1", "NO_COLOR": "1"})


def test_a_run_to_s3_equals_the_local_run_and_reads_back(s3, tmp_path):
    man = write_manifest(tmp_path, shards=3, samples=2)
    assert cli("run", str(man), "--out", str(tmp_path / "local"), "--workers", "0").exit_code == 0
    res = cli("run", str(man), "--out", "s3://runs/a", "--workers", "0")
    assert res.exit_code == 0, res.output
    assert "3 shards made, 0 kept" in res.stdout
    assert s3_checksums("s3://runs/a") == checksums(tmp_path / "local")
    res = cli("verify", "s3://runs/a")
    assert res.exit_code == 0 and "3 of 3 shards good" in res.stdout, res.output
    import numpy as np

    from datafactory import open_dataset

    remote, local = open_dataset("s3://runs/a"), open_dataset(tmp_path / "local")
    assert len(remote) == len(local) == 6
    np.testing.assert_array_equal(remote[5]["rgb"], local[5]["rgb"])
    # a rerun keeps everything; --force makes everything again, the same
    assert (
        "0 shards made, 3 kept"
        in cli("run", str(man), "--out", "s3://runs/a", "--workers", "0").stdout
    )
    res = cli("run", str(man), "--out", "s3://runs/a", "--workers", "0", "--force")
    assert res.exit_code == 0 and "3 shards made" in res.stdout
    assert s3_checksums("s3://runs/a") == checksums(tmp_path / "local")


def test_a_run_to_s3_killed_mid_way_resumes_to_the_same_checksums(s3, tmp_path):
    man = write_manifest(tmp_path, shards=6, samples=2)
    assert cli("run", str(man), "--out", str(tmp_path / "local"), "--workers", "0").exit_code == 0
    ref = checksums(tmp_path / "local")
    url = "s3://runs/killed"
    proc = subprocess.Popen(
        datafactory_cmd("run", str(man), "--out", url, "--workers", "0"),
        env={**quiet_env(), **s3},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while len(s3_checksums(url)) < 2:
            assert proc.poll() is None, "the run ended before it could be killed"
            assert time.monotonic() < deadline, "no shard on S3 after 120 s"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    done = len(s3_checksums(url))
    assert 2 <= done < 6
    res = cli("run", str(man), "--out", url, "--workers", "0")
    assert res.exit_code == 0, res.output
    assert f"{6 - done} shards made, {done} kept" in res.stdout
    assert s3_checksums(url) == ref
    index = json.loads(__import__("s3fs").S3FileSystem().cat_file("runs/killed/dataset.json"))
    assert [s["shard_id"] for s in index["shards"]] == list(range(6))


def test_a_dask_run_to_s3_equals_the_local_run(s3, tmp_path):
    """Two worker processes (started by the run, inheriting the endpoint's environment)
    write the same shards to the object store."""
    man = write_manifest(tmp_path, shards=2, samples=1)
    assert cli("run", str(man), "--out", str(tmp_path / "local"), "--workers", "0").exit_code == 0
    res = cli("run", str(man), "--out", "s3://runs/dask", "--workers", "2")
    assert res.exit_code == 0, res.output
    assert s3_checksums("s3://runs/dask") == checksums(tmp_path / "local")


def test_the_training_reader_reads_an_s3_run_as_the_local_one(s3, tmp_path):
    """``datafactory train``'s data reader (train/data.py) goes through the run directory,
    so an ``s3://`` run gives the same index, scenes, blocked flags, split and samples."""
    pytest.importorskip("torch")
    import pickle

    import numpy as np

    from datafactory.train.data import (
        RunSamples,
        blocked_flags,
        read_index,
        scene_ids,
        split_by_scene,
    )

    man = write_manifest(tmp_path, shards=2, samples=2)
    labelled = "[labels]\nkx = 2\nky = 2\n\n[audit]\ndensity_samples = 0\n"
    man.write_text(man.read_text().replace("[labels]\nenabled = false\n", labelled))
    local = tmp_path / "local"
    assert cli("run", str(man), "--out", str(local), "--workers", "0").exit_code == 0
    res = cli("run", str(man), "--out", "s3://runs/train", "--workers", "0")
    assert res.exit_code == 0, res.output
    url = "s3://runs/train"
    assert read_index(url)["shards"] == read_index(local)["shards"]
    np.testing.assert_array_equal(scene_ids(url), scene_ids(local))
    np.testing.assert_array_equal(blocked_flags(url), blocked_flags(local))
    for a, b in zip(split_by_scene(url), split_by_scene(local), strict=True):
        np.testing.assert_array_equal(a, b)
    remote = RunSamples(url, [0, 3], input_wh=(32, 24))
    here = RunSamples(local, [0, 3], input_wh=(32, 24))
    again = pickle.loads(pickle.dumps(remote))  # what a DataLoader worker gets
    for k in range(2):
        for name, value in here.raw(k).items():
            np.testing.assert_array_equal(remote.raw(k)[name], value)
            np.testing.assert_array_equal(again.raw(k)[name], value)
        for name, value in here[k].items():
            assert bool((remote[k][name] == value).all()), name
