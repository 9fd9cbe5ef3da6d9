"""A real multi-process cluster on loopback: `dask scheduler` and two `dask worker`
processes, `datafactory run --scheduler ADDRESS` against them, and the dask.yaml that
hand-started workers read (it unsets the nanny's MALLOC_TRIM_THRESHOLD_)."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import distributed
import psutil
import pytest
from distributed import Client
from tiny_runs import (
    VENV_BIN,
    checksums,
    datafactory_cmd,
    quiet_env,
    stop,
    wait_for,
    write_manifest,
)

from datafactory.errors import DatafactoryError
from datafactory.executor.dask import DASK_YAML, _connect
from datafactory.manifest import load_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset


def _dask(*args: str, env: dict, log: Path) -> subprocess.Popen:
    with open(log, "w") as fh:
        return subprocess.Popen([str(VENV_BIN / "dask"), *args], env=env, stdout=fh, stderr=fh)


def _scheduler_address(path: Path) -> str | None:
    try:
        return json.loads(path.read_text())["address"]
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return None


def test_datafactory_run_on_a_dask_scheduler_and_two_dask_workers(tmp_path):
    man = write_manifest(tmp_path, shards=4, samples=2)
    run_dataset(load_manifest(man), tmp_path / "ref", workers=0, progress_factory=QuietProgress)
    ref = checksums(tmp_path / "ref")

    sched_file = tmp_path / "scheduler.json"
    env = quiet_env()
    env.pop("DASK_CONFIG", None)
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    procs: list[subprocess.Popen] = []
    children: list[psutil.Process] = []
    try:
        procs.append(
            _dask(
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
                env=env,
                log=tmp_path / "scheduler.log",
            )
        )
        address = wait_for(
            lambda: _scheduler_address(sched_file), 60, "the scheduler file", procs[0]
        )
        assert address.startswith("tcp://127.0.0.1:")
        # One worker reads datafactory's dask.yaml, one does not: the driver must warn
        # about the second, and only the first may run without the slow trim threshold.
        for name, extra in (("with-yaml", {"DASK_CONFIG": str(DASK_YAML)}), ("without", {})):
            procs.append(
                _dask(
                    "worker",
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--host",
                    "127.0.0.1",
                    "--no-dashboard",
                    "--name",
                    name,
                    "--scheduler-file",
                    str(sched_file),
                    env={**env, **extra},
                    log=tmp_path / f"worker-{name}.log",
                )
            )
        with Client(address, timeout="30s", set_as_default=False) as c:
            c.wait_for_workers(2, timeout=60)
            trim = {info["name"]: addr for addr, info in c.scheduler_info()["workers"].items()}
            got = c.run(os.getenv, "MALLOC_TRIM_THRESHOLD_")
            assert got[trim["with-yaml"]] is None
            assert got[trim["without"]] == "65536"
            children = [psutil.Process(pid) for pid in c.run(os.getpid).values()]

        out = tmp_path / "out"
        res = subprocess.run(
            datafactory_cmd("run", str(man), "--out", str(out), "--scheduler", address),
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stderr
        assert "8 samples (4 shards made, 0 kept)" in res.stdout
        assert "MALLOC_TRIM_THRESHOLD_=65536" in res.stderr and str(DASK_YAML) in res.stderr
        assert checksums(out) == ref

        # DASK_SCHEDULER_ADDRESS works as --scheduler does.
        res = subprocess.run(
            datafactory_cmd("run", str(man), "--out", str(out), "--force"),
            env={**env, "DASK_SCHEDULER_ADDRESS": address},
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stderr
        assert "4 shards made" in res.stdout and checksums(out) == ref
    finally:
        for p in reversed(procs):  # workers first, then the scheduler; each by its pid
            stop(p)
        for p in children:  # the worker processes their nannies spawned
            try:
                p.kill()
            except psutil.NoSuchProcess:
                pass


def test_an_unreachable_scheduler_is_one_clear_error():
    with pytest.raises(
        DatafactoryError, match=r"cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'"
    ):
        _connect(distributed, "tcp://127.0.0.1:1", timeout_s=1)
