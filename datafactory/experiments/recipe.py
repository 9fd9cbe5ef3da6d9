"""The recipe file, ``recipes/NAME/recipe.toml``: what to run and which figures to read.

A recipe has a ``[recipe]`` table (its title and a paragraph for the page), and either
``[[step]]`` commands, a ``[flights]`` table (seeds x dynamics of one flights manifest,
expanded by :mod:`datafactory.experiments.plan`) or both; ``[[figure]]`` entries say which
number to read from which output file, ``[[flight_table]]`` which ``flights.json`` a step
writes; ``[recorded]`` holds figures copied from the project's history for a recipe that
has not been rerun by its command yet. Paths are relative to the repository root;
``{out}`` in a command or a path is the recipe's output folder.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from datafactory.errors import DatafactoryError

RECIPE_FILE = "recipe.toml"
RESULTS_FILE = "results.json"
NAME_RE = re.compile(r"[a-z0-9][a-z0-9-]*")


class RecipeError(DatafactoryError):
    """A recipe is missing or malformed, or its outputs lack a figure it names."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class RecipeSection(_Strict):
    """``[recipe]``: how the page introduces the result."""

    title: Annotated[str, Field(min_length=1)]
    summary: str = ""
    """A paragraph under the table: what the figures mean, what to compare."""
    minutes: float | None = None
    """The wall time of the whole recipe on the 2-core reference machine, roughly."""
    order: int = 100
    """Where its section sits on the page (smaller first)."""


class Step(_Strict):
    """``[[step]]``: one command. A leading ``datafactory`` or ``python`` runs this
    interpreter's own, so the recipe needs no PATH."""

    run: Annotated[str, Field(min_length=1)]
    log: str | None = None
    """A file (under the output folder) that receives a copy of the command's output, for a
    ``[[figure]]`` to read with ``regex``."""


class Figure(_Strict):
    """``[[figure]]``: one number from one output file, by JSON key path or regex."""

    key: Annotated[str, Field(pattern=r"^[A-Za-z0-9_.-]+$")]
    """Its name in ``results.json``."""
    label: Annotated[str, Field(min_length=1)]
    file: Annotated[str, Field(min_length=1)]
    json_key: Annotated[str | None, Field(alias="json")] = None
    """Dotted path into the file's JSON, e.g. ``samples_per_s.workers_2``."""
    regex: str | None = None
    """A regular expression whose first group is the number (the last match counts)."""
    scale: float = 1.0
    """Multiplies the number read (e.g. 1000 for seconds to milliseconds)."""
    format: str = ".3g"
    unit: str = ""

    model_config = ConfigDict(extra="forbid", frozen=True, populate_by_name=True)

    @model_validator(mode="after")
    def _one_source(self) -> Figure:
        if (self.json_key is None) == (self.regex is None):
            raise ValueError("give exactly one of json (a key path) and regex")
        if self.regex is not None:
            try:
                if re.compile(self.regex).groups < 1:
                    raise ValueError(f"regex {self.regex!r} has no group for the number")
            except re.error as exc:
                raise ValueError(f"regex {self.regex!r}: {exc}") from None
        try:
            format(1.0, self.format)
        except ValueError:
            raise ValueError(f"format {self.format!r} is not a Python number format") from None
        return self


class FlightsSpec(_Strict):
    """``[flights]``: one flights manifest flown on each seed (``[run] seed``) with each
    dynamics (``[flights] dynamics``); the other keys go to its ``[flights]`` table."""

    manifest: Annotated[str, Field(min_length=1)]
    seeds: Annotated[list[int], Field(min_length=1)]
    dynamics: Annotated[list[Literal["kinematic", "pybullet"]], Field(min_length=1)] = ["kinematic"]
    policies: Annotated[list[str], Field(min_length=1)]
    modes: Annotated[list[Literal["3d", "2d"]], Field(min_length=1)] = ["3d", "2d"]
    count: Annotated[int, Field(ge=1)]
    """Flights per policy, mode, seed and dynamics."""
    max_steps: Annotated[int, Field(ge=1)]
    workers: Annotated[int, Field(ge=0)] = 2
    set: dict[str, dict] = {}
    """More manifest changes, by section: ``set = { flights = { ray_stride = 1 } }``."""
    pooled: list[tuple[str, str]] = [("teacher", "nbv")]
    """Policy pairs whose surface seen is compared pooled over the seeds (a / b)."""

    @model_validator(mode="after")
    def _distinct(self) -> FlightsSpec:
        for what, items in (
            ("seeds", self.seeds),
            ("dynamics", self.dynamics),
            ("policies", self.policies),
            ("modes", self.modes),
        ):
            if len(set(items)) != len(items):
                raise ValueError(f"{what} {items} repeats a value")
        for a, b in self.pooled:
            missing = sorted({a, b} - set(self.policies))
            if missing:
                raise ValueError(f"pooled pair ({a!r}, {b!r}): {missing[0]!r} is not flown")
        return self


class FlightTable(_Strict):
    """``[[flight_table]]``: a ``flights.json`` a step writes, put on the page per mode and
    policy."""

    file: Annotated[str, Field(min_length=1)]
    label: Annotated[str, Field(min_length=1)]


class RecordedFigure(_Strict):
    label: Annotated[str, Field(min_length=1)]
    value: Annotated[str, Field(min_length=1)]
    """As the history wrote it, unit included."""


class Recorded(_Strict):
    """``[recorded]``: the last figures the history holds for a recipe that its command
    has not rerun yet (the page says so); never used once a ``results.json`` exists."""

    date: Annotated[str, Field(pattern=r"^\d{4}-\d{2}-\d{2}$")]
    source: str = "BENCHMARKS history"
    note: str = ""
    figure: Annotated[list[RecordedFigure], Field(min_length=1)]


class Recipe(_Strict):
    """A whole ``recipe.toml``; ``name`` is its folder's name."""

    name: str
    recipe: RecipeSection
    step: list[Step] = []
    flights: FlightsSpec | None = None
    figure: list[Figure] = []
    flight_table: list[FlightTable] = []
    recorded: Recorded | None = None

    @model_validator(mode="after")
    def _something_to_run(self) -> Recipe:
        if not self.step and self.flights is None:
            raise ValueError("a recipe needs [[step]] commands or a [flights] table")
        keys = [f.key for f in self.figure]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ValueError(f"figure key {dup[0]!r} is given twice")
        return self


def parse_value(text: str) -> object:
    """A ``--set`` value as TOML reads it (``2``, ``[1, 2]``, ``"x"``); a bare word is a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_sets(data: dict, sets: dict[str, object], where: str) -> dict:
    """``data`` with dotted-key values replaced (``flights.count`` = 2; a number picks an
    array's entry: ``figure.0.scale``)."""
    out = _deep_copy(data)
    for dotted, value in sets.items():
        parts = dotted.split(".")
        table: dict | list = out
        for p in parts[:-1]:
            if isinstance(table, list):
                if not (p.isdigit() and int(p) < len(table)):
                    raise RecipeError(f"{where}: --set {dotted}: no entry {p} ({len(table)} given)")
                table = table[int(p)]
            else:
                table = table.setdefault(p, {})
            if not isinstance(table, dict | list):
                raise RecipeError(f"{where}: --set {dotted}: {p!r} is not a table")
        last = parts[-1]
        if isinstance(table, list):
            if not (last.isdigit() and int(last) < len(table)):
                raise RecipeError(f"{where}: --set {dotted}: no entry {last} ({len(table)} given)")
            table[int(last)] = value
        else:
            table[last] = value
    return out


def _deep_copy(d):
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def recipe_from_dict(name: str, data: dict, where: str) -> Recipe:
    """Validate a recipe's TOML content; a problem is one line naming ``where`` and the key."""
    if not NAME_RE.fullmatch(name):
        raise RecipeError(
            f"{where}: recipe name {name!r}: lower-case letters, digits and '-' accepted"
        )
    try:
        return Recipe.model_validate({**data, "name": name})
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"].removeprefix("Value error, ")
        more = f" (and {exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
        raise RecipeError(f"{where}: {loc}: {msg}{more}") from None


def recipe_dir(recipes: Path, name: str) -> Path:
    return Path(recipes) / name


def load_recipe(recipes: Path, name: str, sets: dict[str, object] | None = None) -> Recipe:
    """``recipes/NAME/recipe.toml``, with ``sets`` (dotted keys) applied before it is checked."""
    path = recipe_dir(recipes, name) / RECIPE_FILE
    if not Path(recipes).is_dir():
        raise RecipeError(
            f"{recipes}: no recipes folder here (run from the repository's root, or give --recipes)"
        )
    if not path.is_file():
        known = ", ".join(list_recipes(recipes)) or "none"
        raise RecipeError(f"{path}: no such recipe (recipes in {recipes}: {known})")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise RecipeError(f"{path}: not valid TOML: {exc}") from None
    if sets:
        data = apply_sets(data, sets, str(path))
    return recipe_from_dict(name, data, str(path))


def list_recipes(recipes: Path) -> list[str]:
    """The recipe names under ``recipes`` (folders holding a ``recipe.toml``), sorted."""
    root = Path(recipes)
    if not root.is_dir():
        return []
    return sorted(p.parent.name for p in root.glob(f"*/{RECIPE_FILE}"))
