"""`datafactory export`: each format loads back in its own library with the run's values;
an export killed mid-way resumes to the same bytes; a bad --to is one line; an export of
an s3:// run works; --force removes a default export as datafactory's own."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from moto_s3 import s3_endpoint
from typer.testing import CliRunner

from datafactory import open_dataset
from datafactory.cli import app
from datafactory.export import FORMATS, export_run, get_exporter
from datafactory.export.base import DONE, SUMMARY
from datafactory.io.outdir import OWNED
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

runner = CliRunner()

# A finished, labelled tiny run (two scenes, so a split by scene), and an S3 endpoint
# (moto's server). Here, not in a conftest.py: a second ``conftest`` module would shadow
# tests/conftest.py, which tiny_runs imports by that name.
TINY = {
    "run": {"name": "export", "seed": 5, "shards": 3, "samples_per_shard": 2},
    "scenes": {"count": 2, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "audit": {"density_samples": 0},
}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("export") / "run"
    run_dataset(parse_manifest(TINY), out, workers=0, progress_factory=QuietProgress)
    return out


@pytest.fixture(scope="module")
def s3() -> Iterator[dict[str, str]]:
    """An S3 endpoint with a bucket ``exports``; yields the environment that reaches it."""
    pytest.importorskip("s3fs")
    pytest.importorskip("moto.server")
    with s3_endpoint("exports") as env:
        yield env


def cli(*args: str):
    return runner.invoke(app, list(args), env={"CI": "1", "NO_COLOR": "1"})


def tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and DONE not in p.parts
    }


def split_counts(run: Path) -> dict[str, int]:
    index = json.loads((run / "dataset.json").read_text())
    ds = open_dataset(run)
    sid = ds.array("scene_id")
    return {k: int(np.isin(sid, index["split"][k]).sum()) for k in ("train", "validation")}


def test_webdataset_reads_back_every_sample(tiny_run, tmp_path):
    wds = pytest.importorskip("webdataset")
    res = export_run(tiny_run, get_exporter("webdataset"), tmp_path / "wds")
    tars = sorted(str(p) for p in (tmp_path / "wds").glob("*.tar"))
    assert len(tars) == 3 and res["samples"] == 6
    ds = open_dataset(tiny_run)
    got = {s["__key__"]: s for s in wds.WebDataset(tars, shardshuffle=False).decode("rgb8")}
    assert len(got) == len(ds) == 6
    for i, smp in enumerate(ds):
        shard, j = divmod(i, 2)
        s = got[f"s{shard:05d}_i{j:06d}"]
        np.testing.assert_array_equal(s["rgb.png"], smp["rgb"])
        np.testing.assert_array_equal(s["depth.npy"], smp["depth"])  # float32 metres, exact
        np.testing.assert_array_equal(s["goto.npy"], smp["goto"])
        for k in ("scene_id", "non_exposing", "blocked"):  # per-sample scalars stay 0-d
            assert s[f"{k}.npy"].shape == () and s[f"{k}.npy"] == smp[k], k
        assert s["json"]["arrays"]["depth"]["units"] == "m"
        assert s["json"]["camera"]["model"] == "pinhole"


def test_parquet_loads_in_hf_datasets_with_image_features_and_the_split(tiny_run, tmp_path):
    datasets = pytest.importorskip("datasets")
    export_run(tiny_run, get_exporter("parquet"), tmp_path / "pq")
    dd = datasets.load_dataset("parquet", data_dir=str(tmp_path / "pq"))
    assert {k: len(v) for k, v in dd.items()} == split_counts(tiny_run)
    feats = dd["train"].features
    assert isinstance(feats["rgb"], datasets.Image)
    card = (tiny_run / "README.md").read_text()
    from datafactory.io.card import read_card_front_matter

    front = read_card_front_matter(card)
    assert feats._to_yaml_list() == front["dataset_info"]["features"]  # the card says true
    ds = open_dataset(tiny_run)
    for split in dd:
        for row in dd[split]:
            shard, j = int(row["shard_id"]), int(row["index"])
            smp = ds[2 * shard + j]
            np.testing.assert_array_equal(np.asarray(row["rgb"]), smp["rgb"])
            np.testing.assert_array_equal(np.asarray(row["depth"], np.float32), smp["depth"])
            np.testing.assert_array_equal(np.asarray(row["pose"]), smp["pose"])


def test_kubric_depth_is_16_bit_millimetres_and_metadata_has_the_labels(tiny_run, tmp_path):
    import cv2

    export_run(tiny_run, get_exporter("kubric"), tmp_path / "k")
    ds = open_dataset(tiny_run)
    folders = sorted(p.parent for p in (tmp_path / "k").glob("*/*/metadata.json"))
    assert len(folders) == len(ds)
    for folder in folders:
        meta = json.loads((folder / "metadata.json").read_text())
        smp = ds[2 * meta["shard_id"] + meta["index"]]
        assert folder.parent.name == meta["split"]
        d = cv2.imread(str(folder / "depth_00000.png"), cv2.IMREAD_UNCHANGED)
        assert d.dtype == np.uint16 and d.shape == smp["depth"].shape
        want = np.where(
            smp["depth"] > 0,
            np.clip(np.rint(smp["depth"].astype(np.float64) * 1000.0), 1, 65535),
            0,
        )
        np.testing.assert_array_equal(d, want.astype(np.uint16))
        assert meta["depth"]["units"] == "mm" and meta["depth"]["no_hit"] == 0
        rgb = cv2.imread(str(folder / "rgba_00000.png"))[..., ::-1]
        np.testing.assert_array_equal(rgb, smp["rgb"])
        np.testing.assert_allclose(meta["camera"]["T_world_cam"], smp["pose"])
        assert meta["labels"]["goto"] == smp["goto"].tolist()
        assert len(meta["labels"]["candidates"]) == 9


@pytest.mark.parametrize("fmt", sorted(FORMATS))
def test_an_export_killed_mid_way_resumes_to_the_same_bytes(tiny_run, tmp_path, fmt, monkeypatch):
    pytest.importorskip("pyarrow")
    fresh = export_run(tiny_run, get_exporter(fmt), tmp_path / "fresh")
    exporter = get_exporter(fmt)
    real = type(exporter).shard_files
    calls = []

    def dies_on_the_second_shard(self, shard):
        calls.append(shard.shard_id)
        if len(calls) == 2:
            raise KeyboardInterrupt  # a kill between two shards' writes
        return real(self, shard)

    monkeypatch.setattr(type(exporter), "shard_files", dies_on_the_second_shard)
    with pytest.raises(KeyboardInterrupt):
        export_run(tiny_run, exporter, tmp_path / "killed")
    assert not (tmp_path / "killed" / SUMMARY).exists()  # not shown as complete
    monkeypatch.setattr(type(exporter), "shard_files", real)
    again = export_run(tiny_run, exporter, tmp_path / "killed")
    assert again["made"] == 2 and fresh["made"] == 3  # the finished shard was kept
    assert tree(tmp_path / "killed") == tree(tmp_path / "fresh")
    assert export_run(tiny_run, exporter, tmp_path / "killed")["made"] == 0
    assert not [p for p in (tmp_path / "killed").rglob("*") if ".tmp-" in p.name]


def test_a_bad_format_is_one_line_naming_the_accepted_ones(tiny_run):
    res = cli("export", str(tiny_run), "--to", "hdf5")
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert lines == [
        "error: --to 'hdf5': not an export format; accepted: kubric, parquet, webdataset"
    ]


def test_the_cli_exports_into_the_run_and_force_removes_it(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(tiny_run, run)
    res = cli("export", str(run), "--to", "webdataset")
    assert res.exit_code == 0, res.output
    assert "6 samples of 3 shards as webdataset (3 shards written, 0 kept)" in res.stdout
    assert (run / "export" / "webdataset" / SUMMARY).is_file()
    assert set(FORMATS) == {p for p in OWNED["export"]}  # --force knows every format's name
    from datafactory.io.outdir import wipe

    (run / "export" / "mine.txt").write_text("a user's file")
    kept = wipe(run)
    assert not (run / "export" / "webdataset").exists()
    assert kept == [run / "export" / "mine.txt"]


def test_an_s3_run_exports_to_s3_and_reads_back(s3, tiny_run, tmp_path):
    import s3fs

    man = _tiny_manifest(tmp_path)
    from datafactory.manifest import load_manifest

    assert (
        load_manifest(man).hash()
        == json.loads((tiny_run / "dataset.json").read_text())["manifest_hash"]
    )
    res = cli("run", str(man), "--out", "s3://exports/e", "--workers", "0")
    assert res.exit_code == 0, res.output
    fs = s3fs.S3FileSystem()
    fs.invalidate_cache()
    assert fs.cat_file("exports/e/README.md").startswith(b"---\n")  # the card, on S3 too
    res = cli("export", "s3://exports/e", "--to", "webdataset")
    assert res.exit_code == 0, res.output
    fs.invalidate_cache()
    tars = sorted(fs.glob("exports/e/export/webdataset/*.tar"))
    assert len(tars) == 3 and fs.exists("exports/e/export/webdataset/export.json")
    local = tmp_path / "local"
    export_run(tiny_run, get_exporter("webdataset"), local)
    for key in tars:  # the same bytes as the export of the same run on a local disk
        assert fs.cat_file(key) == (local / key.rsplit("/", 1)[1]).read_bytes()
    res = cli("export", "s3://exports/e", "--to", "webdataset")
    assert "(0 shards written, 3 kept)" in res.stdout, res.output


def _tiny_manifest(folder: Path) -> Path:
    """tiny_run's manifest (TINY) as a file."""
    path = folder / "tiny.toml"
    path.write_text(
        """
[run]
name = "export"
seed = 5
shards = 3
samples_per_shard = 2

[scenes]
count = 2

[scenes.procedural]
rooms_x = 1
rooms_y = 2

[camera]
width = 64
height = 48

[audit]
density_samples = 0
"""
    )
    return path
