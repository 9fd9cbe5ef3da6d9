"""The commands a recipe runs, in order. Pure: the recipe and the flights manifest's
content in, commands and the derived manifests' content out (the runner writes them).

A flights recipe flies its manifest once per (seed, dynamics): ``datafactory fly`` takes
no seed on the command line, so each pair gets a derived manifest under
``OUT/manifests/`` (the base manifest with ``[run] seed``, ``[flights] dynamics`` and the
recipe's ``[flights]`` keys changed) and its own output folder ``OUT/fly/SEED-DYNAMICS``.
"""

from __future__ import annotations

import json
import math
import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from datafactory.experiments.recipe import Recipe, RecipeError


@dataclass(frozen=True)
class Command:
    """One command: ``argv`` as written (``datafactory`` and ``python`` still by name)."""

    argv: tuple[str, ...]
    log: Path | None = None
    env: tuple[tuple[str, str], ...] = ()
    """Environment variables set for it (``NAME=VALUE`` words before the command)."""

    def text(self) -> str:
        return shlex.join([f"{k}={v}" for k, v in self.env] + list(self.argv))


@dataclass(frozen=True)
class FlightRun:
    """One (seed, dynamics) of a flights recipe: its manifest and its ``fly`` folder."""

    seed: int
    dynamics: str
    manifest: Path
    out: Path


@dataclass(frozen=True)
class Plan:
    commands: list[Command]
    flight_runs: list[FlightRun] = field(default_factory=list)
    derived: dict[Path, dict] = field(default_factory=dict)
    """Manifest files to write before the commands run: path -> TOML content."""


def fill(text: str, out: Path) -> str:
    return text.replace("{out}", str(out))


def make_plan(recipe: Recipe, out: Path, base_manifest: dict | None = None) -> Plan:
    """The commands of ``recipe`` with its output folder ``out``; ``base_manifest``: the
    content of its ``[flights] manifest`` (needed when it has one)."""
    commands = []
    for st in recipe.step:
        try:
            words = [fill(a, out) for a in shlex.split(st.run)]
        except ValueError as exc:
            raise RecipeError(f"recipe {recipe.name}: step {st.run!r}: {exc}") from None
        env = []
        while words and _ASSIGN.match(words[0]):
            key, _, value = words.pop(0).partition("=")
            env.append((key, value))
        if not words:
            raise RecipeError(f"recipe {recipe.name}: step {st.run!r}: no command")
        commands.append(Command(tuple(words), out / st.log if st.log else None, tuple(env)))
    runs: list[FlightRun] = []
    derived: dict[Path, dict] = {}
    fs = recipe.flights
    if fs is not None:
        assert base_manifest is not None, "a flights recipe needs its manifest's content"
        for seed in fs.seeds:
            for dyn in fs.dynamics:
                tag = f"{seed}-{dyn}"
                mpath = out / "manifests" / f"{tag}.toml"
                derived[mpath] = derived_manifest(base_manifest, recipe, seed, dyn)
                fly_out = out / "fly" / tag
                runs.append(FlightRun(seed, dyn, mpath, fly_out))
                argv = ("datafactory", "fly", str(mpath), "--out", str(fly_out))
                commands.append(Command((*argv, "--workers", str(fs.workers))))
    return Plan(commands, runs, derived)


def derived_manifest(base: dict, recipe: Recipe, seed: int, dynamics: str) -> dict:
    """``base`` flown on ``seed`` with ``dynamics`` and the recipe's ``[flights]`` keys."""
    fs = recipe.flights
    assert fs is not None
    m = _merge(base, fs.set)
    name = m.get("run", {}).get("name", recipe.name)
    changes = {
        "run": {"seed": seed, "name": f"{name}-{seed}-{dynamics}"},
        "flights": {
            "dynamics": dynamics,
            "count": fs.count,
            "max_steps": fs.max_steps,
            "policies": list(fs.policies),
            "modes": list(fs.modes),
        },
    }
    return _merge(m, changes)


def _merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_ASSIGN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*=")


def to_toml(data: dict) -> str:
    """TOML text of a manifest's content (tables of scalars, arrays and inline tables; what
    :func:`tomllib.loads` gives back equal)."""
    lines: list[str] = []
    _table(data, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def _table(data: dict, path: tuple[str, ...], lines: list[str]) -> None:
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    if path and (scalars or not tables):
        lines += ["", f"[{'.'.join(_key(p) for p in path)}]"]
    lines += [f"{_key(k)} = {_value(v)}" for k, v in scalars.items()]
    for k, v in tables.items():
        _table(v, (*path, k), lines)


def _key(k: str) -> str:
    return k if _BARE_KEY.fullmatch(k) else json.dumps(k)


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise RecipeError(f"a manifest value {v!r} has no TOML form here")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise RecipeError(f"a manifest value {v!r} ({type(v).__name__}) has no TOML form here")
