"""Malformed manifests: one clear line each, exit code 2, nothing written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.manifest import Manifest, load_manifest, parse_manifest

ROOT = Path(__file__).resolve().parent.parent


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "m.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        (
            "[run]\nshardz = 2\n",
            "line 2, column 1: [run].shardz: unknown key; did you mean shards?",
        ),
        ("[run]\nzzz = 2\n", "line 2, column 1: [run].zzz: unknown key; accepted keys here: name,"),
        ("[camera]\nwidth = 'wide'\n", '[camera].width = "wide": Input should be a valid integer'),
        (
            "[run]\nsamples_per_shard = -3\n",
            "[run].samples_per_shard = -3: Input should be greater than or equal to 1",
        ),
        (
            "[scenes]\nfiles = ['nope/missing.obj']\n",
            '[scenes].files[0] = "nope/missing.obj": no such file',
        ),
        ("[labels]\nmode = '4d'\n", "[labels].mode = \"4d\": Input should be '3d' or '2d'"),
        ("[run\nname = 1\n", "not valid TOML"),
    ],
)
def test_malformed_manifest_one_line_exit_2_no_output(tmp_path, text, expect):
    man = _write(tmp_path, text)
    out = tmp_path / "out"
    for cmd in (["validate", str(man)], ["run", str(man), "--out", str(out), "--workers", "0"]):
        res = CliRunner().invoke(app, cmd)
        assert res.exit_code == 2, res.output
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert len(lines) == 1, res.output
        assert expect in lines[0] and str(man) in lines[0], lines[0]
        assert "Traceback" not in res.output
        assert not out.exists()


def _cli_lines(*args: str) -> list[str]:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    return [ln for ln in res.stderr.splitlines() if ln.strip()]


def test_validate_puts_each_problem_on_its_line_with_its_place_and_run_on_one(tmp_path):
    man = _write(
        tmp_path,
        "# a comment\n[run]\nsample_per_shard = 4\n\n[labels]\nkxx = 5\n"
        "step_m = 'far'\n[poses]\npitch_deg = 5\n",
    )
    lines = _cli_lines("validate", str(man))
    assert lines == [
        f"error: {man}: line 3, column 1: [run].sample_per_shard: unknown key; "
        "did you mean samples_per_shard?",
        f"error: {man}: line 6, column 1: [labels].kxx: unknown key; did you mean kx?",
        f'error: {man}: line 7, column 10: [labels].step_m = "far": Input should be a valid number',
        f"error: {man}: line 9, column 13: [poses].pitch_deg = 5: a list [min, max] is wanted",
    ]
    (line,) = _cli_lines("run", str(man), "--out", str(tmp_path / "o"), "--workers", "0")
    assert line == "; ".join([lines[0], *(ln.removeprefix(f"error: {man}: ") for ln in lines[1:])])
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    ("text", "expect"),
    [
        ("[labls]\nkx = 1\n", "line 1, column 2: [labls]: unknown section; did you mean [labels]?"),
        (
            "[scenes.procedurl]\nrooms_x = 1\n",
            "line 1, column 2: [scenes.procedurl]: unknown table; did you mean "
            "[scenes.procedural]?",
        ),
        ("[run]\nkx = 3\n", "line 2, column 1: [run].kx: unknown key; kx belongs in [labels]"),
        ("labels = {kx = 2, kxx = 3}\n", "line 1, column 19: [labels].kxx: unknown key; did you"),
        ("labels.kyy = 3\n", "line 1, column 1: [labels].kyy: unknown key; did you mean ky?"),
        (
            "[camera]\nwidth = 8\n[scenes]\nfiles = [\n  'a.obj',\n  3,\n]\n",
            "line 6, column 3: [scenes].files[1] = 3: Input should be a valid string",
        ),
        (
            "[scenes.procedural]\nrooms_x = 2\nroom_size_m = [5, 3]\n",
            "line 3, column 15: [scenes].procedural: room_size_m = [5.0, 3.0]: the minimum",
        ),
        (
            '[run]\nname = """\n[labels]\nkx = 1\n"""\nseed = -1\n',
            "line 6, column 8: [run].seed = -1: Input should be greater than or equal to 0",
        ),
    ],
)
def test_a_problem_names_its_line_and_the_nearest_name(tmp_path, text, expect):
    man = _write(tmp_path, text)
    lines = _cli_lines("validate", str(man))
    assert lines[-1].startswith(f"error: {man}: {expect}"), lines


def test_defaults_are_the_papers_values():
    m = Manifest()
    assert (m.camera.width, m.camera.height, m.camera.fov_deg) == (224, 224, 90.0)
    lab = m.labels
    assert (lab.kx, lab.ky, lab.step_m) == (3, 3, 1.0)
    assert lab.cull_top_fraction == 0.04 and lab.delta_e_threshold == 65.0
    assert lab.non_exposing_fraction == 0.015
    assert m.audit.dense_k == 9


def test_checked_in_manifests_validate():
    for name, samples, grid in [
        ("smoke", None, (3, 3)),
        ("paper-3d", 48400, (3, 3)),
        ("paper-2d", 37172, (3, 1)),
    ]:
        m = load_manifest(ROOT / "manifests" / f"{name}.toml")
        if samples:
            assert m.run.samples == samples
            assert sum(m.run.samples_in_shard(i) for i in range(m.run.shards)) == samples
        assert m.labels.grid == grid


def test_scene_files_resolve_relative_to_the_manifest(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "a.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    m = load_manifest(_write(tmp_path, "[scenes]\nfiles = ['meshes/a.obj']\nup_axis = 'y'\n"))
    assert Path(m.scenes.files[0]) == (tmp_path / "meshes" / "a.obj").resolve()


def test_hash_changes_with_any_setting():
    assert Manifest().hash() != Manifest.model_validate({"labels": {"kx": 4}}).hash()
    assert Manifest().hash() == Manifest.model_validate({}).hash()


def test_the_procedural_config_is_declared_once():
    from datafactory.manifest import ProceduralConfig, ScenesSection
    from datafactory.scenes import procedural

    assert procedural.ProceduralConfig is ProceduralConfig
    assert ScenesSection.model_fields["procedural"].annotation is ProceduralConfig


def _raycast(man):
    return man.model_copy(update={"render": man.render.model_copy(update={"backend": "raycast"})})


def test_the_checked_in_manifests_keep_the_hash_of_the_first_release_on_the_ray_caster():
    """An OUT made by 0.1 (commit 8599676) from an unchanged manifest resumes only while its
    hash is unchanged; a setting added since enters the hash only away from the first
    release's value. The default backend is now ``raster`` (other bytes, so another hash);
    ``backend = "raycast"`` gives the first release's data and hash."""
    root = Path(__file__).resolve().parents[1]
    first = {"smoke": "437ad5f8e169", "paper-3d": "388e125c5e90", "paper-2d": "eb20e00119fb"}
    now = {"smoke": "a62b1b4f6dda", "paper-3d": "834ec3fb70fa", "paper-2d": "4a7c4b9bcb58"}
    for name, h in first.items():
        man = load_manifest(root / f"manifests/{name}.toml")
        assert man.render.backend == "raster"
        if man.labels.mode == "2d":  # the centre-row fallback changed 2D data (and its hash)
            assert _raycast(man).hash() != _raycast(_image_fallback(man)).hash()
            assert _raycast(_image_fallback(man)).hash().startswith(h), name
        else:
            assert _raycast(man).hash().startswith(h), name
        assert man.hash().startswith(now[name]), name


def _image_fallback(man):
    return man.model_copy(update={"labels": man.labels.model_copy(update={"fallback_2d": "image"})})


def test_the_2d_fallback_setting_enters_the_hash_only_for_2d_labels():
    root = Path(__file__).resolve().parents[1]
    three = load_manifest(root / "manifests/smoke.toml")
    assert three.labels.mode == "3d"
    assert three.hash() == _image_fallback(three).hash()  # no effect in 3D, no new hash


def test_a_setting_since_version_1_at_its_first_value_keeps_the_hash():
    """Every setting version 2 added (or whose default it changed), set to the value that
    makes version 1's data, keeps the hash of version 1's data; that value is its model's
    default but for the settings whose default is not version 1's data."""
    from datafactory.config.migration import MANIFEST_VERSION, SINCE_VERSION_1

    assert MANIFEST_VERSION == 2
    defaults = Manifest().resolved()
    first = parse_manifest({"render": {"backend": "raycast"}})
    not_default = set()
    for s in SINCE_VERSION_1:
        table = defaults
        for part in s.section.split("."):
            table = table[part]
        if s.first != table[s.key]:
            not_default.add(f"{s.section}.{s.key}")
        if s.first is None and s.key == "noise":
            continue  # every model off, whatever its settings
        data: dict = {"render": {"backend": "raycast"}}
        inner = data
        for part in s.section.split("."):
            inner = inner.setdefault(part, {})
        inner[s.key] = s.first
        assert parse_manifest(data).hash() == first.hash(), (s.section, s.key)
    assert not_default == {
        "render.backend",  # raster since it was added
        "scenes.appearance",  # the importer of textures
        "scenes.up_axis",  # glTF y-up
        "labels.fallback_2d",  # the centre row of 2D labels
        "camera.noise",  # a table: off is "every model off"
    }


def test_the_migration_leaves_its_input_alone():
    from datafactory.config.migration import as_version_1

    data = Manifest().resolved()
    before = json.dumps(data, sort_keys=True)
    out = as_version_1(data)
    assert json.dumps(data, sort_keys=True) == before
    assert "storeys" not in out["scenes"]["procedural"] and out["scenes"]["up_axis"] == "z"
