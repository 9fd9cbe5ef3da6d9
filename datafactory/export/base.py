"""What every export shares: a shard's samples in memory, the exporter contract, the driver.

The driver (:func:`export_run`) streams a finished run shard by shard, in index order: it
reads one shard, asks the exporter for that shard's files (bytes by relative path, a pure
function of the shard), writes each atomically (tmp then rename; one PUT on an object
store), then the shard's completion marker ``.done/shard-NNNNN.json``. A shard whose marker
matches its source (the digest of its array checksums and the exporter's version) is
skipped, so an export killed at any point resumes where it stopped and ends with the same
bytes; ``export.json``, written last, says the export is complete. Since a shard's files
depend on that shard alone, the export is the same whatever order the shards are made in.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from datafactory.errors import ShardError
from datafactory.io.atomic import write_json
from datafactory.io.location import Location, as_location, write_bytes_atomic
from datafactory.io.rundir import RunDir
from datafactory.io.shard import open_group, read_array, read_manifest
from datafactory.io.split import split_of

DONE = ".done"
"""The folder of the per-shard completion markers (hidden: HF ``datasets`` skips it)."""
SUMMARY = "export.json"


@dataclass(frozen=True)
class ShardSamples:
    """One shard of a finished run, read whole (an export holds one shard at a time).

    ``arrays`` as stored (per-sample arrays have the sample first); ``attrs`` the group's
    attributes (camera model, label method); ``split`` the scene split it belongs to.
    """

    shard_id: int
    scene_id: int
    split: str
    arrays: dict[str, np.ndarray]
    per_sample: frozenset[str]
    attrs: dict

    @property
    def n(self) -> int:
        return len(self.arrays["pose"])

    def key(self, i: int) -> str:
        """A sample's key: ``sSSSSS_iIIIIII`` (no dots, as WebDataset keys need)."""
        return f"s{self.shard_id:05d}_i{i:06d}"

    def sample(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i``'s arrays; an array stored once per shard is given whole."""
        return {k: (a[i] if k in self.per_sample else a) for k, a in self.arrays.items()}


class Exporter(Protocol):
    """One output format: a registry entry of :data:`datafactory.export.FORMATS`."""

    name: str
    version: int
    """Bumped when the bytes it writes change: markers of another version are redone."""

    def shard_files(self, shard: ShardSamples) -> dict[str, bytes]:
        """Every file of one shard's export, by path relative to the export folder."""
        ...


def png_bytes(img: np.ndarray) -> bytes:
    """A lossless PNG of an (H, W) or (H, W, 3) image (RGB order; uint8 or uint16)."""
    import cv2

    a = np.ascontiguousarray(img[..., ::-1] if img.ndim == 3 else img)
    ok, buf = cv2.imencode(".png", a)
    assert ok
    return buf.tobytes()


def npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.asarray(a), allow_pickle=False)  # a 0-d array stays 0-d
    return buf.getvalue()


def json_bytes(obj: object) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode()


def jsonable(a: np.ndarray) -> object:
    """An array as JSON: nested lists, NaN as null."""
    a = np.asarray(a)
    if a.dtype.kind != "f":
        return a.tolist()
    obj = a.astype(object)
    obj[np.isnan(a)] = None
    return obj.tolist()


def source_digest(record: dict) -> str:
    """What a marker is checked against: the shard's array checksums."""
    arrays = record.get("arrays", {})
    text = json.dumps({k: v["checksum"] for k, v in sorted(arrays.items())}, sort_keys=True)
    return "sha256:" + hashlib.sha256(text.encode()).hexdigest()


def read_shard(root: Location, index: dict, entry: dict) -> tuple[ShardSamples, dict]:
    """(the shard's samples, its manifest record) of one index entry."""
    rec = read_manifest(root / entry["manifest"])
    if rec is None:
        raise ShardError(f"{root / entry['manifest']}: missing; the run is not complete")
    g = open_group(root / entry["path"])
    arrays = {k: read_array(g, k) for k in sorted(g.array_keys())}
    from datafactory.io.schema import SCHEMA

    per_sample = frozenset(k for k in arrays if k not in SCHEMA or SCHEMA[k].per_sample)
    scene = int(rec.get("scene_id", int(arrays["scene_id"][0]) if len(arrays["scene_id"]) else 0))
    shard = ShardSamples(
        int(entry["shard_id"]), scene, split_of(index, scene), arrays, per_sample, dict(g.attrs)
    )
    return shard, rec


def _marker(out: Location, shard_id: int) -> Location:
    return out / DONE / f"shard-{shard_id:05d}.json"


def _done(out: Location, shard_id: int, want: dict) -> bool:
    try:
        got = json.loads(_marker(out, shard_id).read_text())
    except (OSError, ValueError):
        return False
    return all(got.get(k) == v for k, v in want.items())


def export_run(
    root: str | Location,
    exporter: Exporter,
    out: str | Location | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Export every shard of the finished run ``root`` to ``out`` (default
    ``root/export/<format>``); returns the summary written to ``out/export.json``.

    ``progress`` is called with the samples of each shard done (or found done).
    """
    run_dir = RunDir.at(root)
    root = run_dir.root
    index = run_dir.read_index("run it first")
    dest = as_location(out) if out is not None else root / "export" / exporter.name
    dest.mkdir(parents=True, exist_ok=True)
    (dest / DONE).mkdir(parents=True, exist_ok=True)
    (dest / SUMMARY).unlink(missing_ok=True)  # from here on the export is not complete
    files: list[str] = []
    made = 0
    for entry in index["shards"]:
        rec = read_manifest(root / entry["manifest"]) or {}
        want = {
            "format": exporter.name,
            "version": exporter.version,
            "shard_id": int(entry["shard_id"]),
            "source": source_digest(rec),
        }
        if _done(dest, int(entry["shard_id"]), want):
            files += json.loads(_marker(dest, int(entry["shard_id"])).read_text())["files"]
            if progress:
                progress(int(entry["samples"]))
            continue
        shard, _ = read_shard(root, index, entry)
        written = exporter.shard_files(shard)
        for rel, data in sorted(written.items()):
            path = dest / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            write_bytes_atomic(path, data)
        write_json(_marker(dest, shard.shard_id), {**want, "files": sorted(written)})
        files += sorted(written)
        made += 1
        if progress:
            progress(shard.n)
    summary = {
        "format": exporter.name,
        "version": exporter.version,
        "source": str(root),
        "manifest_hash": index.get("manifest_hash"),
        "shards": len(index["shards"]),
        "samples": int(index["samples"]),
        "split": index.get("split"),
        "files": sorted(files),
    }
    write_json(dest / SUMMARY, summary)
    return {**summary, "made": made, "out": str(dest)}
