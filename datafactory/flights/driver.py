"""`datafactory fly`: the driver. Resolves which flights are left, maps them, summarises.

OUT holds ``run.json`` (``"command": "fly"``), the scenes, one ``.npz`` per flight
(``flights/MODE/POLICY/flight-NNNNN.npz``, written atomically: a flight's file is its
completion marker, and it records the key it was flown with), ``flights.json`` and the
QA page ``report/index.html``. A rerun flies only the flights whose file is missing or
has another key, so a killed run resumes where it stopped.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from datafactory.errors import OutDirError
from datafactory.flights.fly import flight_key, flight_path, flight_task, read_summary
from datafactory.flights.metrics import PAPER, summarise
from datafactory.flights.policies import resolve_policy
from datafactory.io.atomic import remove_stale_tmp, write_json
from datafactory.io.lock import RunLock
from datafactory.io.outdir import check_out, is_ours, wipe
from datafactory.io.rundir import RunDir
from datafactory.manifest import Manifest
from datafactory.pipeline import make_plan, prepare_scenes
from datafactory.run import check_out_dir
from datafactory.version import code_version

COMMAND = "fly"

Task = tuple[str, str, int]
"""(mode, policy, flight index)."""


def _state(out: Path) -> dict | None:
    try:
        rec = json.loads(RunDir(out).state_path.read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def check_fly_out(out: Path) -> None:
    """Refuse an OUT that holds a dataset (made by ``run``): flights get their own OUT, so
    ``--force`` can never remove a dataset's shards."""
    rec = _state(out)
    if rec is not None and rec.get("command") != COMMAND:
        raise OutDirError(
            f"--out {out}: holds a dataset made by `datafactory run`; give the flights an "
            "OUT of their own, e.g. out/flights-NAME"
        )


def remove_flights(out: Path) -> None:
    """Delete what ``fly`` wrote beyond what :func:`datafactory.io.outdir.wipe` knows:
    the flight files (only the names ``fly`` gives) and ``flights.json``."""
    (out / "flights.json").unlink(missing_ok=True)
    root = out / "flights"
    if not root.is_dir():
        return
    for mode_dir in [p for p in root.iterdir() if p.is_dir()]:
        for pol_dir in [p for p in mode_dir.iterdir() if p.is_dir()]:
            for p in pol_dir.iterdir():
                if p.is_file() and (p.name.startswith("flight-") or ".flight-" in p.name):
                    p.unlink()
            if not any(pol_dir.iterdir()):
                pol_dir.rmdir()
        if not any(mode_dir.iterdir()):
            mode_dir.rmdir()
    if not any(root.iterdir()):
        shutil.rmtree(root)


def fly_tasks(man: Manifest, policies: Sequence[str], n: int) -> list[Task]:
    return [(str(m), p, i) for m in man.flights.modes for p in policies for i in range(n)]


def run_flights(
    man: Manifest,
    out: Path,
    policies: Sequence[str] | None = None,
    n_flights: int | None = None,
    workers: int | None = 0,
    scheduler: str | None = None,
    force: bool = False,
    progress: Callable[[int, int], Callable[[int], None]] | None = None,
) -> dict:
    """Fly every missing flight of ``man`` into ``out``; write ``flights.json`` and the QA page.

    Parameters
    ----------
    policies : names (``--policy``), default ``[flights] policies``.
    n_flights : flights per mode and policy (``--flights``), default ``[flights] count``.
    workers, scheduler : the executor (:func:`datafactory.executor.open_executor`).
    force : fly everything again (and rebuild the scenes), even from another manifest.
    progress : ``progress(total, already_done)`` returns the callback a finished flight
        calls with 1.

    Returns the ``flights.json`` content plus ``"made"``, ``"kept"`` and ``"report"``.
    """
    from datafactory.executor import open_executor

    out = Path(out)
    where = "--policy" if policies else "[flights].policies"
    names = [resolve_policy(p, where) for p in (policies or man.flights.policies)]
    n = n_flights or man.flights.count
    check_out(out, force)
    check_fly_out(out)
    rd, man_hash = RunDir(out), man.hash()
    with RunLock(out):
        check_out_dir(man, rd, force, man_hash)
        if force and is_ours(out):
            wipe(out)
            remove_flights(out)
        rd.write_state({"manifest_hash": man_hash, "manifest": man.resolved(), "command": COMMAND})
        plan = make_plan(man, rd.absolute(), prepare_scenes(man, rd), manifest_hash=man_hash)
        keys: dict[tuple[str, str], str] = {
            (m, p): flight_key(man, m, p) for m in man.flights.modes for p in names
        }
        tasks = fly_tasks(man, names, n)
        done: dict[Task, dict] = {}
        for m, p, i in tasks:
            path = flight_path(out, m, p, i)
            remove_stale_tmp(path.parent)
            rec = read_summary(path, keys[(m, p)])
            if rec is not None:
                done[(m, p, i)] = rec
        todo = [t for t in tasks if t not in done]
        tick = progress(len(tasks), len(done)) if progress else None
        # Longest first (the oracle renders a dozen views a step), so no worker is left
        # with a long tail; results come back in the order given.
        order = sorted(todo, key=lambda t: (not t[1].startswith("nbv"), t))
        if scheduler is None:  # compile the numba kernels once, before local workers start
            from datafactory.flights.scene import warm_up
            from datafactory.render import prepare_backend

            prepare_backend(man.render.backend)
            warm_up()
        with open_executor(workers, scheduler, len(order), man.render.threads) as ex:
            run_plan = replace(plan, render_threads=ex.render_threads)
            recs = ex.map(
                flight_task,
                [(run_plan, m, p, i, keys[(m, p)]) for m, p, i in order],
                progress=tick,
                name="flight",
            )
        done.update(zip(order, recs, strict=True))
        result = summary(man, names, n, done)
        write_json(out / "flights.json", result)
        from datafactory.flights.report import write_flights_report

        report = write_flights_report(out, result)
    return {**result, "made": len(todo), "kept": len(tasks) - len(todo), "report": str(report)}


def summary(man: Manifest, names: Sequence[str], n: int, done: dict[Task, dict]) -> dict:
    """``flights.json``: per mode, the table of every policy and the paper's figures."""
    modes = {}
    for m in man.flights.modes:
        modes[m] = {
            "policies": {p: summarise([done[(m, p, i)] for i in range(n)]) for p in names},
            "paper": PAPER.get(m, {}),
        }
    return {
        "manifest_hash": man.hash(),
        "code_version": code_version(),
        "flights_per_policy": n,
        "settings": man.flights.model_dump(mode="json"),
        "labels_method": man.labels.method,
        "labels_count": man.labels.count,
        "camera": man.camera.model_dump(mode="json"),
        "cores": os.cpu_count(),
        "modes": modes,
    }
