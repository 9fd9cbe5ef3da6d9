"""Recipes (`datafactory experiment`): a tiny recipe runs and records its figures with the
machine, the code and the manifests; the page is rendered from the results; a bad recipe
is one clear line; the checked-in recipes render into the checked-in BENCHMARKS.md."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.experiments import runner
from datafactory.experiments.figures import flight_rows, pooled_flights
from datafactory.experiments.plan import make_plan, to_toml
from datafactory.experiments.recipe import RecipeError, load_recipe, recipe_from_dict
from datafactory.experiments.render import flights_tables, load_page_inputs, render_page
from datafactory.manifest import load_manifest

ROOT = Path(__file__).resolve().parents[1]

TINY = """
[recipe]
title = "A tiny result"
summary = "Two numbers from two files."

[[step]]
run = '''python -c "import json, sys; json.dump({'a': {'b': 0.25}}, open(sys.argv[1], 'w'))" {out}/a.json manifests/smoke.toml'''

[[step]]
run = "RATE=12.5 python -c \\"import os; print('rate: ' + os.environ['RATE'] + ' steps/s')\\""
log = "rate.log"

[[figure]]
key = "b_ms"
label = "b, ms"
file = "{out}/a.json"
json = "a.b"
scale = 1000.0
format = ".1f"

[[figure]]
key = "rate"
label = "rate"
file = "{out}/rate.log"
regex = 'rate: ([0-9.]+)'
unit = "steps/s"
"""


def _recipes(tmp_path: Path, name: str = "tiny", text: str = TINY) -> Path:
    d = tmp_path / "recipes" / name
    d.mkdir(parents=True)
    (d / "recipe.toml").write_text(text)
    return tmp_path / "recipes"


def cli(*args: str):
    return CliRunner().invoke(app, list(args), env={"CI": "1", "NO_COLOR": "1", "COLUMNS": "200"})


def test_a_tiny_recipe_runs_and_records_its_figures(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # the recipe's paths are the repository's
    recipes = _recipes(tmp_path)
    out = tmp_path / "out"
    res, written = runner.run_recipe(load_recipe(recipes, "tiny"), out, recipes)
    assert written == [out / "results.json", recipes / "tiny" / "results.json"]
    on_disk = json.loads(written[1].read_text())
    assert on_disk == json.loads(written[0].read_text()) == json.loads(json.dumps(res))
    assert res["figures"]["b_ms"]["value"] == pytest.approx(250.0)
    assert res["figures"]["rate"] == {
        "label": "rate",
        "value": 12.5,
        "format": ".3g",
        "unit": "steps/s",
    }
    assert res["command"] == "datafactory experiment tiny" and res["overrides"] == {}
    assert res["date"].endswith("Z") and len(res["steps"]) == 2
    m = res["machine"]
    assert m["nproc"] >= 1 and m["cpu"] and len(m["load_start"]) == len(m["load_end"]) == 3
    assert set(res["code"]) == {"describe", "dirty", "version"}
    smoke = res["manifests"]["manifests/smoke.toml"]
    assert smoke["manifest_hash"] == load_manifest(ROOT / "manifests/smoke.toml").hash()
    assert len(smoke["sha256"]) == 64
    assert (out / "rate.log").read_text() == "rate: 12.5 steps/s\n"


def test_a_changed_recipe_leaves_the_recorded_results_alone(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    recipes = _recipes(tmp_path)
    recipe = load_recipe(recipes, "tiny", {"figure.1.scale": 2.0})
    res, written = runner.run_recipe(recipe, tmp_path / "o", recipes, {"figure.1.scale": "2"})
    assert written == [tmp_path / "o" / "results.json"]
    assert not (recipes / "tiny" / "results.json").exists()
    assert res["figures"]["rate"]["value"] == 25.0
    assert res["command"] == "datafactory experiment tiny --set figure.1.scale=2"


def test_a_run_starts_from_an_empty_out_unless_resumed(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    recipes = _recipes(tmp_path)
    out = tmp_path / "o"
    runner.run_recipe(load_recipe(recipes, "tiny"), out, recipes)
    (out / "stale.json").write_text("{}")
    res, _ = runner.run_recipe(load_recipe(recipes, "tiny"), out, recipes, resume=True)
    assert (out / "stale.json").exists() and res["resumed"] is True
    runner.run_recipe(load_recipe(recipes, "tiny"), out, recipes)
    assert not (out / "stale.json").exists()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    with pytest.raises(RecipeError, match="was not made by datafactory experiment"):
        runner.run_recipe(load_recipe(recipes, "tiny"), foreign, recipes)


def test_a_failed_step_records_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    text = TINY.replace("print('rate: ' + os.environ['RATE'] + ' steps/s')", "raise SystemExit(3)")
    recipes = _recipes(tmp_path, text=text)
    with pytest.raises(RecipeError, match=r"step 2/2 .* failed with exit code 3"):
        runner.run_recipe(load_recipe(recipes, "tiny"), tmp_path / "o", recipes)
    assert not list(tmp_path.rglob("results.json"))


def test_the_renderer_turns_results_into_the_table(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    recipes = _recipes(tmp_path)
    runner.run_recipe(load_recipe(recipes, "tiny"), tmp_path / "o", recipes)
    intro, items = load_page_inputs(recipes)
    page = render_page("# Benchmarks", items)
    assert "## A tiny result" in page
    assert "Command: `datafactory experiment tiny`." in page
    assert "| b, ms | 250.0 |" in page and "| rate | 12.5 steps/s |" in page
    assert "Two numbers from two files." in page
    res = items[0][1]
    assert res is not None and res["date"] in page and res["machine"]["cpu"] in page


def test_a_recipe_never_run_shows_its_recorded_figures_as_such():
    data = tomllib.loads(TINY)
    data["recorded"] = {"date": "2026-12-23", "figure": [{"label": "RMSE", "value": "43.30 px"}]}
    page = render_page("# B", [(recipe_from_dict("tiny", data, "t"), None, "")])
    assert "Not yet rerun by the recipe command; last recorded figures (2026-12-23" in page
    assert "| RMSE | 43.30 px |" in page


@pytest.mark.parametrize(
    "text,message",
    [
        ("[recipe]\ntitle = 'x'\n", "a recipe needs [[step]] commands or a [flights] table"),
        (TINY + "\n[oops]\n", "oops: Extra inputs are not permitted"),
        (
            TINY.replace('json = "a.b"', ""),
            "figure.0: give exactly one of json (a key path) and regex",
        ),
        (TINY.replace("rate: ([0-9.]+)", "rate: [0-9.]+"), "has no group for the number"),
        ("[recipe\n", "not valid TOML"),
    ],
)
def test_a_bad_recipe_is_one_line_naming_the_file_and_key(tmp_path, text, message):
    recipes = _recipes(tmp_path, text=text)
    res = cli("experiment", "tiny", "--recipes", str(recipes), "--dry-run")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]
    assert str(recipes / "tiny" / "recipe.toml") in lines[0]


def test_an_unknown_recipe_or_a_missing_figure_is_one_line(tmp_path, monkeypatch):
    res = cli("experiment", "nope", "--recipes", str(_recipes(tmp_path)))
    assert res.exit_code == 2 and "no such recipe (recipes in" in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    monkeypatch.chdir(ROOT)
    recipes = _recipes(tmp_path / "b", text=TINY.replace('json = "a.b"', 'json = "a.c"'))
    with pytest.raises(RecipeError, match=r"no key 'a\.c' \('c' missing at a; has b\)"):
        runner.run_recipe(load_recipe(recipes, "tiny"), tmp_path / "o", recipes)


FLIGHTS = """
[recipe]
title = "Flights"

[flights]
manifest = "manifests/flights-smoke.toml"
seeds = [11, 12]
dynamics = ["kinematic", "pybullet"]
policies = ["teacher", "nbv"]
modes = ["3d"]
count = 2
max_steps = 5
"""


def _fake_flights(seen: dict[str, float], ends: dict[str, int]) -> dict:
    row = {
        "flights": 2,
        "steps": {"mean": 5.0},
        "step_s": {"median": 0.1},
        "ends": ends,
    }
    return {
        "modes": {
            "3d": {
                "policies": {
                    p: {**row, "surface_seen_pct": {"mean": v, "std": 1.0}} for p, v in seen.items()
                }
            }
        }
    }


def test_a_flights_recipe_flies_derived_manifests_and_pools_the_seeds(tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    recipes = _recipes(tmp_path, "fl", FLIGHTS)
    recipe = load_recipe(recipes, "fl")
    plan = make_plan(
        recipe, tmp_path / "plan", tomllib.loads(Path(recipe.flights.manifest).read_text())
    )
    assert len(plan.commands) == 4 and all(
        c.argv[:2] == ("datafactory", "fly") for c in plan.commands
    )
    for fr in plan.flight_runs:  # each derived manifest is a manifest fly accepts
        fr.manifest.parent.mkdir(parents=True, exist_ok=True)
        fr.manifest.write_text(to_toml(plan.derived[fr.manifest]))
        man = load_manifest(fr.manifest)
        assert man.run.seed == fr.seed and man.flights.dynamics == fr.dynamics
        assert (man.flights.count, man.flights.max_steps, man.flights.modes) == (2, 5, ["3d"])
        assert man.labels.count == "voxels"  # the rest is the base manifest's

    def fake_fly(cmd):  # what `datafactory fly` writes, without flying
        out = Path(cmd.argv[cmd.argv.index("--out") + 1])
        seed, dyn = out.name.split("-")
        scale = 0.5 if dyn == "pybullet" else 1.0
        seen = {"teacher": scale * int(seed), "nbv": scale * 2 * int(seed)}
        out.mkdir(parents=True, exist_ok=True)
        flights = _fake_flights(seen, {"bbox": 1, "max_steps": 1})
        (out / "flights.json").write_text(json.dumps(flights))
        return 0

    monkeypatch.setattr(runner, "run_command", fake_fly)
    res, _ = runner.run_recipe(recipe, tmp_path / "o", recipes)
    rows = res["flights"]["rows"]
    assert len(rows) == 8 and {r["collisions"] for r in rows} == {1}
    ratios = {(r["dynamics"], r["mode"]): r["ratio"] for r in res["flights"]["pooled"]["ratios"]}
    assert ratios == {("kinematic", "3d"): 0.5, ("pybullet", "3d"): 0.5}
    dyn = res["flights"]["pooled"]["dynamics_ratios"]
    assert [d["surface_seen"] for d in dyn] == [0.5, 0.5]
    page = render_page("# B", [(recipe, res, "")])
    # the page: one row per policy, one column per (mode, dynamics); the ratios likewise
    assert "| teacher | 11.5%, 2 of 4 |" in page
    assert "| teacher / nbv | 50.0% (" in page
    assert (
        "Code version, each seed's figures and manifest hashes: `recipes/fl/results.json`." in page
    )
    # the docs' full table keeps each seed's figures
    full = "\n".join(flights_tables(res["flights"], recipe.flights))
    assert "| kinematic | 3d | teacher | 11.00 ± 1.00 | 12.00 ± 1.00 | **11.50** | 2 / 4 |" in full


def test_flight_rows_read_what_fly_writes():
    rows = flight_rows(_fake_flights({"forward": 20.0}, {"contact": 2, "bbox": 1}), "f")
    assert rows[0]["collisions"] == 3 and rows[0]["surface_seen_pct_mean"] == 20.0
    with pytest.raises(RecipeError, match="not a flights.json"):
        flight_rows({"modes": {"3d": {}}}, "f")
    assert pooled_flights([], [("teacher", "nbv")])["ratios"] == []


def test_the_checked_in_page_is_rendered_from_the_checked_in_recipes():
    intro, items = load_page_inputs(ROOT / "recipes")
    names = {r.name for r, _, _ in items}
    assert {"factory-bench", "env-speed", "flights-dynamics", "train-explorer", "dagger"} <= names
    page = render_page(intro, items)
    assert page.count("\n") <= 400
    assert (ROOT / "BENCHMARKS.md").read_text() == page, (
        "BENCHMARKS.md is stale: run `datafactory experiment --render`"
    )


def test_the_docs_tables_are_rendered_from_the_checked_in_recipes():
    from datafactory.experiments.render import DOC_BLOCK, doc_pages, fill_doc_tables

    _, items = load_page_inputs(ROOT / "recipes")
    results = {r.name: (r, res) for r, res, _ in items}
    blocks = 0
    for page in doc_pages(ROOT):
        text = page.read_text()
        blocks += len(DOC_BLOCK.findall(text))
        assert fill_doc_tables(text, results, str(page)) == text, (
            f"{page.name}'s recipe tables are stale: run `datafactory experiment --render`"
        )
    assert blocks >= 2  # the README's flights and docs/flights.md's


def test_a_docs_table_names_a_recipe_that_exists():
    from datafactory.experiments.render import fill_doc_tables

    text = "a\n<!-- recipe-table: no-such -->\nold\n<!-- end recipe-table -->\n"
    with pytest.raises(RecipeError, match="no-such"):
        fill_doc_tables(text, {}, "page.md")


def test_a_models_policy_is_shown_by_its_path_under_the_working_directory(tmp_path):
    from datafactory.experiments.figures import policy_label

    ckpt = tmp_path / "out" / "m" / "model.pt"
    assert policy_label(f"model:{ckpt}", tmp_path) == "model:out/m/model.pt"
    assert policy_label(f"model-gt-depth:{ckpt}", tmp_path) == "model-gt-depth:out/m/model.pt"
    assert policy_label("model:/elsewhere/model.pt", tmp_path) == "model:/elsewhere/model.pt"
    assert policy_label("teacher", tmp_path) == "teacher"


def test_a_shipped_model_is_shown_by_the_name_a_recipe_flies_it_by(tmp_path):
    """``fly`` records ``model:explorer-lite0`` as its file's absolute path; the page (and
    a recipe's ``pooled`` pairs, which name it ``model:NAME``) read the name again."""
    from datafactory.experiments.figures import policy_label, pooled_flights
    from datafactory.flights.policies import SHIPPED_MODELS, model_path

    shipped = SHIPPED_MODELS / "explorer-lite0.safetensors"
    assert model_path("explorer-lite0", "--policy", "model:explorer-lite0") == shipped
    assert policy_label(f"model:{shipped}", tmp_path) == "model:explorer-lite0"
    other = tmp_path / "models" / "explorer-lite0.safetensors"  # not the repository's
    assert policy_label(f"model:{other}", tmp_path) == "model:models/explorer-lite0.safetensors"
    rows = [
        {
            "dynamics": "kinematic",
            "mode": "3d",
            "policy": pol,
            "seed": 1,
            "surface_seen_pct_mean": seen,
            "surface_seen_pct_std": 1.0,
            "steps_mean": 50.0,
            "step_s_median": 0.01,
            "collisions": 0,
            "flights": 10,
        }
        for pol, seen in ((policy_label(f"model:{shipped}"), 27.0), ("teacher", 30.0))
    ]
    ratios = pooled_flights(rows, [("model:explorer-lite0", "teacher")])["ratios"]
    assert [round(r["ratio"], 3) for r in ratios] == [0.9]
