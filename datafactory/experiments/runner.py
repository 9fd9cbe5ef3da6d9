"""Run a recipe: write its derived manifests, run its commands one after the other, read its
figures and write ``results.json`` atomically (nothing is written if a command fails).

``results.json``::

    recipe, title, format       the recipe's name and title; format 1
    command                     the one command that remakes the file
    overrides                   --set values ({} for a recorded run)
    resumed                     whether OUT kept an interrupted run's outputs (--resume)
    date                        UTC, ISO 8601, when the run finished
    wall_s                      the whole run; steps[]: each command and its wall_s
    code                        git describe, dirty flag, datafactory's code_version
    machine                     cores, CPU model, RAM, Python, load average at start and end
    manifests                   per manifest file read: sha256 of the file, Manifest.hash()
    figures                     key -> {label, value, format, unit}
    flights                     a flights recipe: rows per (seed, dynamics, mode, policy), pooled
    flight_tables               per [[flight_table]]: label, file, rows per (mode, policy)
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

from datafactory.errors import DatafactoryError
from datafactory.experiments.figures import figure_value, flight_rows, pooled_flights
from datafactory.experiments.plan import Command, Plan, fill, make_plan, to_toml
from datafactory.experiments.recipe import RESULTS_FILE, Recipe, RecipeError, recipe_dir
from datafactory.version import machine_info

RESULTS_FORMAT = 1
MARKER = ".datafactory-experiment"
"""Marks an output folder as a recipe's: only such a folder is emptied for a fresh run."""

Say = Callable[[str], None]


def machine(load_start: tuple[float, ...] | None = None) -> dict:
    """This machine: cores, CPU model, RAM, Python and the load average (1, 5, 15 min) now,
    as ``load_end``, beside ``load_start`` when given."""
    out = {**machine_info(), "platform": platform.platform(terse=True)}
    now = [round(x, 2) for x in os.getloadavg()]
    if load_start is not None:
        out["load_start"] = [round(x, 2) for x in load_start]
    out["load_end"] = now
    return out


def code_state(root: Path) -> dict:
    """``git describe --always --dirty`` of the checkout, the dirty flag, and the package's
    :func:`~datafactory.version.code_version`."""
    from datafactory.version import code_version

    try:
        describe = subprocess.run(
            ["git", "-C", str(root), "describe", "--always", "--dirty", "--tags"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        describe = None
    return {
        "describe": describe,
        "dirty": bool(describe and describe.endswith("-dirty")),
        "version": code_version(),
    }


def manifest_hashes(paths: list[Path]) -> dict[str, dict]:
    """Per manifest file: the sha256 of its bytes, and its :meth:`Manifest.hash` (None with
    the reason when it is not a manifest this code reads)."""
    from datafactory.manifest import load_manifest

    out: dict[str, dict] = {}
    for p in paths:
        rec: dict = {"sha256": hashlib.sha256(p.read_bytes()).hexdigest()}
        try:
            rec["manifest_hash"] = load_manifest(p, check_files=False).hash()
        except DatafactoryError as exc:
            rec["manifest_hash"], rec["error"] = None, str(exc)
        out[str(p)] = rec
    return out


def command_argv(argv: tuple[str, ...]) -> list[str]:
    """A leading ``datafactory`` or ``python`` runs this interpreter's own."""
    head, rest = argv[0], list(argv[1:])
    if head == "datafactory":
        return [sys.executable, "-m", "datafactory.cli", *rest]
    if head in ("python", "python3"):
        return [sys.executable, *rest]
    return [head, *rest]


def run_command(cmd: Command) -> int:
    """Run ``cmd``, its output on this console (and copied to ``cmd.log``)."""
    argv = command_argv(cmd.argv)
    env = {**os.environ, **dict(cmd.env)} if cmd.env else None
    try:
        if cmd.log is None:
            return subprocess.run(argv, env=env).returncode
        cmd.log.parent.mkdir(parents=True, exist_ok=True)
        with (
            open(cmd.log, "w", encoding="utf-8") as log,
            subprocess.Popen(
                argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
            ) as proc,
        ):
            assert proc.stdout is not None
            for line in proc.stdout:
                sys.stdout.write(line)
                log.write(line)
            return proc.wait()
    except FileNotFoundError:
        raise RecipeError(f"{cmd.text()}: no such program {argv[0]!r}") from None


def manifests_of(plan: Plan) -> list[Path]:
    """The manifest files a plan's commands read: every existing ``.toml`` argument."""
    seen: dict[Path, None] = {}
    for c in plan.commands:
        for a in c.argv[1:]:
            if a.endswith(".toml") and Path(a).is_file():
                seen[Path(a)] = None
    return list(seen)


def base_manifest(recipe: Recipe) -> dict | None:
    if recipe.flights is None:
        return None
    p = Path(recipe.flights.manifest)
    if not p.is_file():
        raise RecipeError(f"recipe {recipe.name}: flights.manifest {p}: no such file")
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"{p}: not valid TOML: {exc}") from None


def _read(path: Path, as_json: bool, what: str) -> object:
    if not path.is_file():
        raise RecipeError(f"{what}: {path} was not written")
    text = path.read_text(encoding="utf-8")
    if not as_json:
        return text
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise RecipeError(f"{what}: {path}: not JSON ({exc})") from None


def collect(recipe: Recipe, plan: Plan, out: Path) -> dict:
    """The figures and flight tables of a finished run."""
    res: dict = {"figures": {}}
    for fig in recipe.figure:
        path = Path(fill(fig.file, out))
        content = _read(path, fig.json_key is not None, f"figure {fig.key}")
        res["figures"][fig.key] = {
            "label": fig.label,
            "value": figure_value(fig, content, f"figure {fig.key}: {path}"),
            "format": fig.format,
            "unit": fig.unit,
        }
    if plan.flight_runs:
        rows = []
        for fr in plan.flight_runs:
            path = fr.out / "flights.json"
            for r in flight_rows(_read(path, True, "flights"), str(path)):  # type: ignore[arg-type]
                rows.append({"seed": fr.seed, "dynamics": fr.dynamics, **r})
        assert recipe.flights is not None
        res["flights"] = {"rows": rows, "pooled": pooled_flights(rows, recipe.flights.pooled)}
    tables = []
    for ft in recipe.flight_table:
        path = Path(fill(ft.file, out))
        data = _read(path, True, f"flight_table {ft.label}")
        dyn = data.get("settings", {}).get("dynamics") if isinstance(data, dict) else None
        rows = [{"dynamics": dyn, **r} for r in flight_rows(data, str(path))]  # type: ignore[arg-type]
        tables.append({"label": ft.label, "file": str(path), "rows": rows})
    if tables:
        res["flight_tables"] = tables
    return res


def experiment_command(name: str, sets: dict[str, str]) -> str:
    extra = "".join(f" --set {k}={v}" for k, v in sets.items())
    return f"datafactory experiment {name}{extra}"


def fresh_out(out: Path, resume: bool) -> None:
    """Make ``out`` ready: emptied (it must be a recipe's, by its marker) unless ``resume``,
    so that every figure comes from this run's commands."""
    if out.exists() and not resume:
        if not (out / MARKER).is_file():
            raise RecipeError(
                f"--out {out}: exists and was not made by datafactory experiment; "
                "remove it or give another folder"
            )
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).touch()


def run_recipe(
    recipe: Recipe,
    out: Path,
    recipes: Path,
    sets: dict[str, str] | None = None,
    say: Say = lambda s: None,
    root: Path = Path("."),
    resume: bool = False,
) -> tuple[dict, list[Path]]:
    """Run every command of ``recipe`` into ``out`` and write ``out/results.json``; without
    ``sets`` (a run of the recipe as checked in) also ``recipes/NAME/results.json``.
    ``out`` is emptied first unless ``resume`` (the commands then keep what they finished:
    ``fly`` and ``run`` resume). Returns the results and the files written."""
    from datafactory.io.atomic import write_json

    sets = dict(sets or {})
    plan = make_plan(recipe, out, base_manifest(recipe))
    fresh_out(out, resume)
    for path, content in plan.derived.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(
            "# Derived by `datafactory experiment`: not checked in.\n" + to_toml(content)
        )
    load_start = os.getloadavg()
    t0 = time.perf_counter()
    steps = []
    n = len(plan.commands)
    for i, cmd in enumerate(plan.commands, 1):
        say(f"step {i}/{n} (at {_mmss(time.perf_counter() - t0)}): {cmd.text()}")
        ts = time.perf_counter()
        rc = run_command(cmd)
        wall = time.perf_counter() - ts
        if rc != 0:
            where = (
                f"; its output is above and in {cmd.log}" if cmd.log else "; its output is above"
            )
            raise RecipeError(
                f"recipe {recipe.name}: step {i}/{n} `{cmd.text()}` failed with exit code {rc}"
                f"{where}; nothing was recorded"
            )
        say(f"step {i}/{n} done in {_mmss(wall)}")
        steps.append({"run": cmd.text(), "wall_s": round(wall, 2)})
    wall_s = time.perf_counter() - t0
    results = {
        "format": RESULTS_FORMAT,
        "recipe": recipe.name,
        "title": recipe.recipe.title,
        "command": experiment_command(recipe.name, sets),
        "overrides": sets,
        "resumed": resume,
        "date": dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat().replace("+00:00", "Z"),
        "wall_s": round(wall_s, 1),
        "steps": steps,
        "code": code_state(root),
        "machine": machine(load_start),
        "manifests": manifest_hashes(manifests_of(plan)),
        **collect(recipe, plan, out),
    }
    written = [out / RESULTS_FILE]
    write_json(written[0], results)
    if not sets:
        written.append(recipe_dir(recipes, recipe.name) / RESULTS_FILE)
        write_json(written[1], results)
    return results, written


def _mmss(s: float) -> str:
    m, sec = divmod(int(round(s)), 60)
    return f"{m}:{sec:02d}"
