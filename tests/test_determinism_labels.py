"""Labelled shards are bit-identical in-process (multi-threaded ray casts) and on 2 Dask workers."""

from __future__ import annotations

import json

import pytest

from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset


def _checksums(out):
    return {
        p.name: {k: v["checksum"] for k, v in json.loads(p.read_text())["arrays"].items()}
        for p in sorted((out / "shards").glob("*.manifest.json"))
    }


@pytest.mark.parametrize("method", ["paint", "geometric"])  # geometric: adaptive, stride 4
def test_labelled_shards_identical_in_process_and_on_two_workers(tmp_path, method):
    man = parse_manifest(
        {
            "run": {"name": "det", "seed": 5, "shards": 3, "samples_per_shard": 2},
            "scenes": {"count": 2, "procedural": {"rooms_x": 2, "rooms_y": 1}},
            "camera": {"width": 96, "height": 72},
            "labels": {"method": method},
            "audit": {"density_samples": 0},
        }
    )
    sums = {}
    for workers in (0, 2):
        out = tmp_path / f"w{workers}"
        run_dataset(man, out, workers=workers, progress_factory=QuietProgress)
        sums[workers] = _checksums(out)
    assert len(sums[0]) == 3
    assert all({"goto", "lookat", "unseen_count", "rgb"} <= set(v) for v in sums[0].values())
    assert sums[0] == sums[2]
