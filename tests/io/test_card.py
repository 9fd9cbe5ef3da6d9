"""The dataset card: ``OUT/README.md`` written with the index by every run, in the Hugging
Face layout (front matter with features, splits and sizes), listing only what the index
lists; the seeded scene split in ``dataset.json``; ``--force`` removes both as its own."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from tiny_runs import write_manifest

from datafactory.io.card import (
    CARD,
    PREVIEW,
    card_text,
    hf_features,
    read_card_front_matter,
    scene_split,
)
from datafactory.manifest import load_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("card")
    man = write_manifest(root, shards=3, samples=2)
    out = root / "run"
    run_dataset(load_manifest(man), out, workers=0, progress_factory=QuietProgress)
    return out


def test_every_run_writes_a_card_in_the_hugging_face_layout(made):
    text = (made / CARD).read_text()
    front = read_card_front_matter(text)
    index = json.loads((made / "dataset.json").read_text())
    info = front["dataset_info"]
    per_scene = {0: 4, 1: 2}  # shards 0, 2 in scene 0 and shard 1 in scene 1
    assert {s["name"]: s["num_examples"] for s in info["splits"]} == {
        k: sum(per_scene[i] for i in index["split"][k]) for k in ("train", "validation")
    }
    assert sum(s["num_bytes"] for s in info["splits"]) <= info["dataset_size"]
    assert info["dataset_size"] > 0 and front["size_categories"] == ["n<1K"]
    names = [f["name"] for f in info["features"]]
    assert names[:4] == ["key", "shard_id", "index", "rgb"] and "depth" in names
    assert index["manifest_hash"] in text
    assert "| `depth` | (N, 48, 64) | float32 | m |" in text
    assert "room-a.ply" in text and "room-b.ply" in text  # the scenes' sources
    assert "datafactory.open_dataset" in text and f"![preview]({PREVIEW})" in text
    assert (made / PREVIEW).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p for p in made.iterdir() if ".tmp-" in p.name]


def test_the_card_features_are_those_datasets_writes(made):
    datasets = pytest.importorskip("datasets")
    rec = json.loads((made / "shards" / "shard-00000.manifest.json").read_text())
    feats = hf_features(rec["arrays"])
    front = read_card_front_matter((made / CARD).read_text())
    assert datasets.Features.from_dict(feats)._to_yaml_list() == front["dataset_info"]["features"]


def test_the_split_is_by_scene_seeded_and_stored_in_the_index(made):
    index = json.loads((made / "dataset.json").read_text())
    assert index["split"] == scene_split(3, [0, 1])
    assert sorted(index["split"]["train"] + index["split"]["validation"]) == [0, 1]
    twenty = scene_split(9, list(range(20)))
    assert twenty == scene_split(9, list(range(20)))  # seeded
    assert len(twenty["validation"]) == 3 and not set(twenty["train"]) & set(twenty["validation"])
    assert twenty != scene_split(10, list(range(20)))
    assert scene_split(9, [0]) is None  # one scene: no split by scene


def test_the_card_lists_only_the_shards_the_index_lists(made):
    index = json.loads((made / "dataset.json").read_text())
    recs = [json.loads((made / s["manifest"]).read_text()) for s in index["shards"]]
    partial = {**index, "shards": index["shards"][:1], "samples": 2}
    text = card_text(partial, recs[:1], {0: 1000}, 0, preview=False)
    assert "- 2 samples in 1 shards" in text and "![preview]" not in text
    front = read_card_front_matter(text)
    assert sum(s["num_examples"] for s in front["dataset_info"]["splits"]) == 2


def test_force_removes_the_card_as_its_own(made, tmp_path):
    from typer.testing import CliRunner

    from datafactory.cli import app

    out = tmp_path / "run"
    shutil.copytree(made, out)
    (out / ".README.md.tmp-1-abc").write_text("half")
    man = write_manifest(tmp_path / "m", shards=1, samples=1, seed=4)
    res = CliRunner().invoke(
        app,
        ["run", str(man), "--out", str(out), "--workers", "0", "--force"],
        env={"CI": "1", "NO_COLOR": "1"},
    )
    assert res.exit_code == 0, res.output
    assert "- 1 samples in 1 shards" in (out / CARD).read_text()  # the new run's, not kept
    assert not (out / ".README.md.tmp-1-abc").exists()
