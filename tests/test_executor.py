"""The executors: determinism across executors and worker counts, a killed worker,
a shard that fails deterministically, progress fed from the workers, MALLOC_TRIM, the
same ordered ``map`` in-process and on Dask, ``datafactory label`` on Dask, and a local
cluster that lets its workers exit by themselves."""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import signal
from pathlib import Path

import dask
import numpy as np
import psutil
import pytest
from distributed import Client
from tiny_runs import checksums, write_manifest
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.errors import ShardError
from datafactory.executor import AUDIT_CHUNK, open_executor
from datafactory.executor.dask import (
    DASK_OVERRIDES,
    LOCAL_MALLOC_OVERRIDES,
    DaskExecutor,
    cluster_client,
    dask_render_threads,
    local_cluster,
)
from datafactory.executor.local import LocalExecutor
from datafactory.io.rundir import RunDir
from datafactory.manifest import load_manifest
from datafactory.pipeline import make_shard
from datafactory.progress import QuietProgress
from datafactory.run import pending_shards, plan_run, run_dataset


@pytest.fixture(scope="module")
def client():
    """Two single-threaded worker processes, shared by the tests of this module."""
    with local_cluster(2) as cluster, Client(cluster, set_as_default=False) as c:
        yield c


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict]:
    """The tiny manifest made in-process: the checksums every executor must give."""
    tmp = tmp_path_factory.mktemp("ref")
    man_path = write_manifest(tmp, shards=4, samples=2)
    run_dataset(load_manifest(man_path), tmp / "out", workers=0, progress_factory=QuietProgress)
    return man_path, checksums(tmp / "out")


def test_same_checksums_in_process_and_on_dask_with_1_or_2_workers(reference, tmp_path):
    man_path, ref = reference
    man = load_manifest(man_path)
    assert len(ref) == man.run.shards
    for workers in (1, 2):
        prog_box = {}

        def factory(m, box=prog_box):
            box["p"] = QuietProgress(m)
            return box["p"]

        res = run_dataset(man, tmp_path / f"w{workers}", workers=workers, progress_factory=factory)
        assert res["made"] == man.run.shards
        assert checksums(tmp_path / f"w{workers}") == ref
        assert prog_box["p"].samples == man.run.samples  # fed from the workers, counted once
    # Different shards draw different samples.
    assert ref[0]["rgb"] != ref[1]["rgb"] and ref[0]["pose"] != ref[2]["pose"]


def test_a_killed_worker_is_replaced_and_the_run_completes_identically(tmp_path):
    man = load_manifest(write_manifest(tmp_path, shards=8, samples=2))
    plan = plan_run(man, tmp_path / "out")
    ref_out = tmp_path / "ref"
    LocalExecutor().map_shards(plan_run(man, ref_out), range(man.run.shards), make_shard)
    with local_cluster(2) as cluster, Client(cluster, set_as_default=False) as c:
        killed = []

        def kill_a_busy_worker(n: int) -> None:  # progress, called as the first shard finishes
            if killed:
                return
            busy = [w for w, keys in c.processing().items() if keys] or list(c.processing())
            pid = c.run(os.getpid, workers=[busy[0]])[busy[0]]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

        recs = DaskExecutor(c).map_shards(
            plan, list(range(man.run.shards)), make_shard, progress=kill_a_busy_worker
        )
        assert killed
    assert sorted(r["shard_id"] for r in recs) == list(range(man.run.shards))
    assert pending_shards(plan) == []
    assert checksums(tmp_path / "out") == checksums(ref_out)


def _break_scene(out: Path, scene_id: int, how: str) -> None:
    p = RunDir(out).scene_path(scene_id)
    if how == "garbage":  # np.load fails: a SceneError, not retried
        p.write_bytes(b"not a scene")
    else:  # loads, lacks arrays: a SceneError naming what is missing (was a KeyError)
        np.savez(p, vertices=np.zeros((0, 3)))


@pytest.mark.parametrize("how", ["garbage", "missing-arrays"])
def test_a_failing_shard_fails_the_run_after_the_others_finish(client, tmp_path, how):
    man = load_manifest(write_manifest(tmp_path, shards=4, samples=2))
    plan = plan_run(man, tmp_path / "out")
    _break_scene(tmp_path / "out", 1, how)  # shards 1 and 3 use scene 1
    with pytest.raises(ShardError) as err:
        DaskExecutor(client, retries=1).map_shards(plan, list(range(4)), make_shard)
    msg = str(err.value)
    assert msg.startswith("2 shard(s) failed")
    assert "shard 1: " in msg and "shard 3: " in msg and "shard 0" not in msg
    assert "SceneError" in msg and ("not a file in the archive" in msg) == (how == "missing-arrays")
    assert pending_shards(plan) == [1, 3]  # the good shards were finished and kept


def test_in_process_failures_name_the_shard_too(tmp_path):
    man = load_manifest(write_manifest(tmp_path, shards=3, samples=1))
    plan = plan_run(man, tmp_path / "out")
    _break_scene(tmp_path / "out", 1, "garbage")
    with pytest.raises(
        ShardError, match=r"1 shard\(s\) failed:\nshard 1: SceneError: cannot read scene"
    ):
        LocalExecutor().map_shards(plan, [0, 1, 2], make_shard)
    assert pending_shards(plan) == [1]


def test_workers_do_not_inherit_the_nannys_malloc_trim_threshold(client):
    # Without the override the nanny would export 65536 to every worker.
    assert dask.config.get("distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_") == 65536
    with dask.config.set(DASK_OVERRIDES):
        assert dask.config.get("distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_") is None
    got = client.run(os.getenv, "MALLOC_TRIM_THRESHOLD_")
    assert len(got) == 2 and "65536" not in got.values()
    # The nanny's other variables still apply (one BLAS thread per worker).
    assert client.run(os.getenv, "OMP_NUM_THREADS") == dict.fromkeys(got, "1")


def test_local_workers_keep_freed_memory_for_reuse(client):
    """glibc's thresholds of a local cluster's workers (LOCAL_MALLOC_OVERRIDES)."""
    for key, value in LOCAL_MALLOC_OVERRIDES.items():
        got = client.run(os.getenv, key.rsplit(".", 1)[1])
        assert len(got) == 2 and set(got.values()) == {str(value)}, (key, got)


def test_the_local_cluster_leaves_the_driver_environment_alone(tmp_path, monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_", raising=False)
    with local_cluster(1):
        pass
    assert "OMP_NUM_THREADS" not in os.environ
    assert "MALLOC_MMAP_THRESHOLD_" not in os.environ
    assert os.environ.get("MALLOC_TRIM_THRESHOLD_") != "65536"


def test_map_gives_the_same_ordered_results_and_progress_in_process_and_on_dask(client):
    args = [(7, 2), (9, 4), (1, 5), (8, 3)]
    weights = [1, 2, 3, 4]
    got = {}
    for name, ex in (("local", LocalExecutor()), ("dask", DaskExecutor(client))):
        done: list[int] = []
        got[name] = (ex.map(divmod, args, weights, done.append, "divmod"), sum(done))
    assert got["local"] == got["dask"] == ([divmod(*a) for a in args], sum(weights))


def test_open_executor_policy():
    with open_executor(0, None, n_tasks=4, render_threads=3) as ex:
        assert isinstance(ex, LocalExecutor) and ex.render_threads == 3 and ex.chunk(10) == 1
    with open_executor(2, None, n_tasks=0) as ex:  # nothing to map: no cluster
        assert isinstance(ex, LocalExecutor) and ex.render_threads == 0
    assert dask_render_threads(0) == 1 and dask_render_threads(2) == 2
    assert DaskExecutor(None).chunk(10) == AUDIT_CHUNK


def test_label_on_dask_gives_the_checksums_of_label_in_process(tmp_path):
    man = load_manifest(write_manifest(tmp_path, shards=2, samples=1))
    run_dataset(man, tmp_path / "cap", workers=0, progress_factory=QuietProgress)
    captured = checksums(tmp_path / "cap")
    got = {}
    for workers in ("0", "2"):
        out = tmp_path / f"w{workers}"
        shutil.copytree(tmp_path / "cap", out)
        res = CliRunner().invoke(app, ["label", str(out), "--workers", workers])
        assert res.exit_code == 0, res.output
        assert "labelled 2 samples in 2 shards" in res.output
        got[workers] = checksums(out)
    assert got["0"] == got["2"]
    assert set(got["0"][0]) > set(captured[0]) and got["0"][0]["rgb"] == captured[0]["rgb"]


def test_a_worker_slow_to_exit_is_let_exit_not_killed(tmp_path):
    # A worker's interpreter teardown took > 4 s on a loaded machine, and the nanny's
    # fixed 4 s allowance killed it. Here each worker's exit takes 5 s (an atexit sleep).
    logs: list[str] = []
    handler = logging.Handler(logging.INFO)
    handler.emit = lambda record: logs.append(record.getMessage())  # type: ignore[method-assign]
    nanny_log = logging.getLogger("distributed.nanny")
    nanny_log.addHandler(handler)
    try:
        with local_cluster(2) as cluster, Client(cluster, set_as_default=False) as c:
            pids = c.run(os.getpid)
            # Builtins only, so that the worker unpickles the hook without this module.
            for addr, pid in pids.items():
                done = tmp_path / f"exited-{pid}"
                code = f"import time; time.sleep(5.0); open({str(done)!r}, 'w').close()"
                c.run(atexit.register, exec, code, {}, workers=[addr])
    finally:
        nanny_log.removeHandler(handler)
    assert len(pids) == 2
    assert not [m for m in logs if "still alive" in m or "killed" in m], logs
    # Each worker ran its exit to the end, and no worker process is left.
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"exited-{p}" for p in pids.values()
    )
    assert not [p for p in pids.values() if psutil.pid_exists(p)]


def test_the_run_s_workers_exit_with_their_heaps_frozen(tmp_path):
    # Frozen objects are left out of the collector's passes at interpreter teardown, the
    # bulk of a worker's exit. Each worker records the count at its exit.
    with cluster_client(2) as c:
        for addr, pid in c.run(os.getpid).items():
            code = f"import gc; open({str(tmp_path / str(pid))!r}, 'w').write(str(gc.get_freeze_count()))"
            c.run(atexit.register, exec, code, {}, workers=[addr])
    counts = [int(p.read_text()) for p in tmp_path.iterdir()]
    assert len(counts) == 2 and min(counts) > 10_000, counts
