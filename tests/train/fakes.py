"""A fake finished run for the training tests: shards written by the real shard writer,
with an index like ``datafactory run``'s, and labels the networks can learn (Goto on a
depth step edge), so the tests need neither the renderer nor the labeller."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from datafactory.io.atomic import write_json
from datafactory.io.shard import write_shard
from datafactory.manifest import parse_manifest

CAM_WH = (64, 48)


K = 9
"""Candidate moves per sample (3 x 3)."""


def fake_sample(
    rng: np.random.Generator, w: int = 64, h: int = 48, blocked: bool = False
) -> dict[str, np.ndarray]:
    """A capture of a wall at ``near`` with a deeper opening right of column ``c``: Goto on
    the edge at mid-height, Lookat inside the opening; the RGB shades the depth. A
    ``blocked`` sample is a wall with no opening and no valid candidate."""
    c = int(rng.integers(8, w - 8))
    near, far = float(rng.uniform(1.0, 2.0)), float(rng.uniform(4.0, 8.0))
    depth = np.full((h, w), near, np.float32)
    if not blocked:
        depth[:, c:] = far
    valid = np.zeros(K, bool) if blocked else rng.random(K) < 0.6
    if not blocked and not valid.any():
        valid[int(rng.integers(0, K))] = True
    depth[: h // 8, :] = 0.0  # a band of no-hit rays (0), as a ray into nothing reads
    shade = (255 * (1 - depth / 8.0)).clip(0, 255).astype(np.uint8)
    rgb = np.stack([shade, shade // 2, 255 - shade], axis=-1)
    rgb = (rgb + rng.integers(0, 8, rgb.shape)).clip(0, 255).astype(np.uint8)
    goto = np.array([c, (h - 1) / 2.0], np.float32)
    lookat = np.array([(c + w - 1) / 2.0, (h - 1) / 2.0 + 4.0], np.float32)
    # the valid candidates of the grid column nearest the edge expose most
    col = np.abs((np.arange(3) + 0.5) * w / 3 - 0.5 - c).argmin()
    counts = np.where(valid, np.where(np.arange(K) % 3 == col, 100, 10), 0).astype(np.int32)
    return {
        "rgb": rgb,
        "depth": depth,
        "goto": goto,
        "lookat": lookat,
        "candidate_valid": valid,
        "unseen_count": counts,
    }


def make_fake_run(
    out: Path,
    scenes: int = 6,
    per_scene: int = 8,
    seed: int = 0,
    wh: tuple[int, int] = CAM_WH,
    with_blocked: bool = True,
    split: dict[str, list[int]] | None = None,
    labels: dict | None = None,
) -> Path:
    """``out`` as a finished run: one shard per scene, ``per_scene`` samples each, every
    4th one blocked. ``with_blocked``: the shards hold the ``blocked`` array (else only
    ``candidate_valid``, as shards made before it); ``split``: dataset.json's scene split;
    ``labels``: its manifest's ``[labels]``."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    man = parse_manifest(
        {
            "run": {"name": "fake", "seed": seed, "shards": scenes, "samples_per_shard": per_scene},
            "scenes": {"count": scenes},
            "camera": {"width": wh[0], "height": wh[1]},
            **({"labels": labels} if labels else {}),
        }
    )
    records = []
    for sid in range(scenes):
        samples = [fake_sample(rng, *wh, blocked=i % 4 == 3) for i in range(per_scene)]
        arrays = {k: np.stack([s[k] for s in samples]) for k in samples[0]}
        arrays["scene_id"] = np.full(per_scene, sid, np.int32)
        arrays["non_exposing"] = ~arrays["candidate_valid"].any(axis=1)
        if with_blocked:
            arrays["blocked"] = ~arrays["candidate_valid"].any(axis=1)
        records.append(write_shard(out / "shards", sid, arrays, {"samples": per_scene}))
    index = {
        "name": "fake",
        "manifest": man.resolved(),
        "manifest_hash": man.hash(),
        "code_version": "test",
        "scenes": {str(i): f"scenes/scene-{i:05d}.npz" for i in range(scenes)},
        "shards": [
            {
                "shard_id": r["shard_id"],
                "path": f"shards/{r['path']}",
                "manifest": f"shards/{Path(r['path']).stem}.manifest.json",
                "samples": r["samples"],
            }
            for r in records
        ],
        "samples": scenes * per_scene,
    }
    if split is not None:
        index["split"] = split
    write_json(out / "dataset.json", index)
    return out
