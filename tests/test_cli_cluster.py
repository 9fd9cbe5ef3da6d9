"""The commands that start a local Dask cluster, run as a user runs them: the console
shows no Dask INFO line unless ``--log-level info`` asks for it, and a pybullet
``fly --workers 2`` ends with every process it started (no worker killed by its nanny)."""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path

import psutil
from tiny_runs import datafactory_cmd, quiet_env, write_manifest

FLY = """
[run]
name = "tiny-fly"
seed = 1

[scenes]
count = 1

[scenes.procedural]
rooms_x = 1
rooms_y = 2

[camera]
width = 64
height = 48

[labels]
method = "geometric"

[flights]
count = 1
max_steps = 3
policies = ["forward"]
dynamics = "pybullet"
painted_samples = 2000
"""
"""One flight in each mode (3D, 2D): one for each of the two workers."""


def _run_watching_descendants(args: list[str], cwd: Path) -> tuple[subprocess.Popen, str, dict]:
    """Run a command to its end; its output and every process under it seen meanwhile
    (pid -> command line)."""
    proc = subprocess.Popen(
        args, cwd=cwd, env=quiet_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    chunks: list[str] = []
    reader = threading.Thread(target=lambda: chunks.append(proc.stdout.read()))  # type: ignore[union-attr]
    reader.start()
    seen: dict[int, str] = {}
    top = psutil.Process(proc.pid)
    while proc.poll() is None:
        try:
            for p in top.children(recursive=True):
                seen.setdefault(p.pid, " ".join(p.cmdline()))
        except psutil.Error:  # it or a child ended between the calls
            pass
        time.sleep(0.05)
    reader.join(timeout=30)
    return proc, "".join(chunks), seen


def _still_running(pids) -> list[int]:
    """Those of ``pids`` that run (a zombie has exited: only its exit status is left)."""
    alive = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                alive.append(pid)
        except psutil.NoSuchProcess:
            pass
    return alive


def test_a_pybullet_fly_on_two_workers_ends_every_process_and_prints_no_dask_info(tmp_path):
    (tmp_path / "fly.toml").write_text(FLY)
    proc, out, seen = _run_watching_descendants(
        datafactory_cmd("fly", "fly.toml", "--out", "out", "--workers", "2"), tmp_path
    )
    assert proc.returncode == 0, out
    assert "2 flights flown" in out
    workers = [pid for pid, cmd in seen.items() if "spawn_main" in cmd]
    assert len(workers) == 2, seen
    # Warnings still show by default: the nanny's "still alive after 4.0 seconds,
    # killing" would be here.
    assert "distributed." not in out and "killing" not in out, out
    # The workers were joined before the command returned; multiprocessing's resource
    # tracker ends when it sees the command's end.
    deadline = time.monotonic() + 10.0
    while _still_running(seen) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _still_running(seen), {p: seen[p] for p in _still_running(seen)}


def test_a_run_prints_dask_info_only_with_log_level_info(tmp_path):
    man = write_manifest(tmp_path, shards=2, samples=1)
    outs = {}
    for name, flag in (("default", []), ("info", ["--log-level", "info"])):
        proc, outs[name], _ = _run_watching_descendants(
            datafactory_cmd("run", str(man), "--out", name, "--workers", "2", *flag), tmp_path
        )
        assert proc.returncode == 0, outs[name]
        assert "2 samples (2 shards made" in outs[name]
    assert "distributed." not in outs["default"], outs["default"]
    info = outs["info"]
    assert "INFO distributed.scheduler:" in info and "INFO distributed.nanny:" in info
    # Each nanny closed its worker, and no worker process ended by a signal or an error.
    assert info.count("Nanny asking worker to close") == 2, info
    assert "Worker process" not in info, info
