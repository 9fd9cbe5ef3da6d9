"""`datafactory experiment`: run a checked-in recipe (recipes/NAME/recipe.toml), record its
figures in recipes/NAME/results.json and render BENCHMARKS.md from every recipe's results
(see :mod:`datafactory.experiments`)."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Annotated

import typer

from datafactory.cli.common import domain_errors

RECIPES = Path("recipes")
PAGE = Path("BENCHMARKS.md")


@domain_errors
def experiment(
    name: Annotated[
        str | None,
        typer.Argument(
            help="A recipe: a folder of recipes/ with a recipe.toml.", show_default=False
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Where its commands write (default: out/experiments/NAME; with --set, a "
            "folder named after the changes).",
            show_default=False,
        ),
    ] = None,
    sets: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="KEY=VALUE: change the recipe before it runs, e.g. --set flights.count=2 "
            "(repeat for several). A changed recipe writes OUT/results.json only: the "
            "recorded results and the page stay as they are.",
            show_default=False,
        ),
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume",
            help="Keep what an interrupted run of the recipe finished in OUT (by default OUT "
            "is emptied first, so every figure comes from this run).",
        ),
    ] = False,
    list_: Annotated[bool, typer.Option("--list", help="List the recipes and exit.")] = False,
    dry_run: Annotated[
        bool, typer.Option("--dry-run", help="Print the commands it would run, run nothing.")
    ] = False,
    render: Annotated[
        bool,
        typer.Option(
            "--render",
            help="Only render the page from the recipes' results.json (no NAME needed).",
        ),
    ] = False,
    recipes: Annotated[
        Path, typer.Option("--recipes", help="The recipes folder.", show_default=True)
    ] = RECIPES,
    page: Annotated[Path, typer.Option("--page", help="The page rendered.")] = PAGE,
) -> None:
    """Run recipe NAME: its commands one after the other, then its figures, the machine
    (cores, CPU, load at start and end), the code version, the date and the manifests'
    hashes into recipes/NAME/results.json (written whole or not at all), and BENCHMARKS.md
    rendered again. A failed command records nothing."""
    from rich.console import Console

    from datafactory.experiments.plan import make_plan
    from datafactory.experiments.recipe import (
        RecipeError,
        list_recipes,
        load_recipe,
        parse_value,
    )
    from datafactory.experiments.render import write_page
    from datafactory.experiments.runner import base_manifest, run_recipe

    console = Console(stderr=True)
    if list_:
        for n in list_recipes(recipes):
            r = load_recipe(recipes, n)
            about = f" (about {r.recipe.minutes:g} min)" if r.recipe.minutes else ""
            typer.echo(f"{n}: {r.recipe.title}{about}")
        return
    if render:
        lines = write_page(recipes, page)
        typer.echo(f"rendered {page} ({lines} lines) from {recipes}/")
        return
    if name is None:
        raise RecipeError("give a recipe NAME (--list shows them), or --render")
    raw: dict[str, str] = {}
    for s in sets or ():
        key, eq, value = s.partition("=")
        if not eq or not key:
            raise RecipeError(f"--set {s!r}: give KEY=VALUE, e.g. flights.count=2")
        raw[key.strip()] = value.strip()
    recipe = load_recipe(recipes, name, {k: parse_value(v) for k, v in raw.items()})
    if out is None:
        tag = ""
        if raw:
            tag = "-set-" + hashlib.sha256(repr(sorted(raw.items())).encode()).hexdigest()[:8]
        out = Path("out") / "experiments" / f"{name}{tag}"
    if dry_run:
        plan = make_plan(recipe, out, base_manifest(recipe))
        for p in plan.derived:
            typer.echo(f"# writes {p}")
        for c in plan.commands:
            typer.echo(c.text())
        return
    res, written = run_recipe(
        recipe, out, recipes, raw, say=lambda s: console.rule(s, align="left"), resume=resume
    )
    for f in res.get("figures", {}).values():
        typer.echo(f"{f['label']}: {format(f['value'], f['format'])} {f['unit']}".rstrip())
    for p in res.get("flights", {}).get("pooled", {}).get("ratios", []):
        ratio = "n/a" if p["ratio"] is None else f"{100 * p['ratio']:.1f}%"
        typer.echo(f"{p['dynamics']} {p['mode']}: {p['a']} / {p['b']}, pooled over seeds: {ratio}")
    typer.echo("wrote " + ", ".join(map(str, written)))
    if not raw:
        lines = write_page(recipes, page)
        typer.echo(f"rendered {page} ({lines} lines)")


def register(app: typer.Typer) -> None:
    app.command()(experiment)
