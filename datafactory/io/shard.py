"""Shards: a Zarr v3 group plus a JSON manifest beside it (the completion marker)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import zarr

from datafactory.errors import ShardError
from datafactory.io import zarrfiles
from datafactory.io.atomic import replace_dir, tmp_name, write_json
from datafactory.io.location import Location, is_remote, remove_tree, zarr_store
from datafactory.io.schema import spec

SHARD_FORMAT = 2
"""2: per-sample arrays are Zarr v3 *sharded* (one file per array per shard); 1 had a
file per sample and array. Both read the same through zarr."""
SHARD_LEVEL_ARRAYS = frozenset({"intrinsics", "candidate_pixels"})
"""Arrays stored once per shard; every other array has the sample as its first axis."""


def read_array(group: zarr.Group, name: str, index: int | slice | tuple = ...) -> np.ndarray:  # type: ignore[assignment]
    """``group[name][index]`` as a numpy array (the whole array by default)."""
    arr = group[name]
    if not isinstance(arr, zarr.Array):
        raise ShardError(f"{name!r} in {group.store_path} is a group, not an array")
    return np.asarray(arr[index])


def shard_name(shard_id: int) -> str:
    return f"shard-{shard_id:05d}"


def shard_paths(shards_dir: Location, shard_id: int) -> tuple[Location, Location]:
    """(zarr group path, manifest json path)."""
    name = shard_name(shard_id)
    return shards_dir / f"{name}.zarr", shards_dir / f"{name}.manifest.json"


def array_checksum(arr: np.ndarray) -> str:
    """sha256 over dtype, shape and C-order bytes: independent of chunking and codec."""
    a = np.ascontiguousarray(arr)
    h = hashlib.sha256()
    h.update(f"{a.dtype.str}|{a.shape}|".encode())
    h.update(a.tobytes())
    return "sha256:" + h.hexdigest()


def _chunks(arr: np.ndarray) -> tuple[int, ...]:
    # One sample per chunk for image-like arrays, so a reader fetches what it needs.
    if arr.ndim >= 3:
        return (1, *arr.shape[1:])
    return arr.shape if arr.size else (1,) * max(arr.ndim, 1)


def _sharding(arr: np.ndarray, chunks: tuple[int, ...]) -> tuple[int, ...] | None:
    """Zarr v3 sharding of a per-sample array: all its one-sample chunks in one file.

    A file per sample and array made ~4 files a sample (200k for the paper's 48,400
    samples), which shared filesystems handle badly; one file per array per shard keeps
    a reader's one-sample read (the shard's index says where the chunk lies) and writes
    faster (2.0 against 3.1-4.0 ms per sample for rgb + depth in a probe of 100 samples).
    """
    if arr.size and arr.ndim >= 3 and arr.shape[0] > 1 and chunks[0] == 1:
        return arr.shape
    return None


def write_shard(
    shards_dir: Location,
    shard_id: int,
    arrays: dict[str, np.ndarray],
    meta: dict,
    attrs: dict | None = None,
) -> dict:
    """Write a shard atomically and return its manifest.

    Every array is written with the ``dimension_names`` and attributes (units, frame,
    meaning) of :data:`datafactory.io.schema.ARRAYS`, and the group with ``attrs``
    (:func:`datafactory.io.schema.group_attrs`: the camera model, the label method);
    neither changes an array's bytes or checksum. An array the schema does not describe
    is refused (:class:`ShardError`) before anything is written.

    The group is written under a temporary name and renamed (on an object store: in
    place, see :mod:`datafactory.io.location`); the manifest (with a checksum per
    array), the completion marker, is written last and atomically. A local shard's files
    are written by :mod:`~datafactory.io.zarrfiles` (zarr's own bytes, without its
    per-array overhead), a remote one's by zarr.
    """
    specs = {name: spec(name) for name in arrays}
    shards_dir.mkdir(parents=True, exist_ok=True)
    final, manifest_path = shard_paths(shards_dir, shard_id)
    manifest_path.unlink(missing_ok=True)  # from here on the shard is not complete
    tmp: Location
    if is_remote(final):  # no rename of a prefix on an object store: written in place
        remove_tree(final)
        tmp = final
    else:
        tmp = tmp_name(final)
    group_attrs = {"datafactory_shard_format": SHARD_FORMAT, **(attrs or {})}
    layouts = {}
    for name in sorted(arrays):
        arr = np.asarray(arrays[name])
        chunks = _chunks(arr)
        sp = specs[name]
        dims = sp.dims if len(sp.dims) == arr.ndim else None
        layouts[name] = (arr, chunks, _sharding(arr, chunks), dims, sp.attrs())
    plans = None if is_remote(tmp) else _fast_plans(layouts)
    if plans is not None:
        zarrfiles.write_group(Path(str(tmp)), group_attrs, plans)
    else:
        write_group_zarr(tmp, group_attrs, layouts)
    entries = {
        name: {"shape": list(arr.shape), "dtype": arr.dtype.str, "checksum": array_checksum(arr)}
        for name, (arr, *_) in layouts.items()
    }
    if not is_remote(final) and not is_remote(tmp):
        replace_dir(tmp, final)
    record = {
        "format": SHARD_FORMAT,
        "shard_id": shard_id,
        "path": final.name,
        "arrays": entries,
        **meta,
    }
    write_json(manifest_path, record)
    return record


def _fast_plans(layouts: dict) -> list[tuple[np.ndarray, zarrfiles.ArrayFiles]] | None:
    """Every array with its :mod:`~datafactory.io.zarrfiles` plan, or None if one has a
    layout that module does not write (then zarr writes the whole shard)."""
    plans = []
    for name, (arr, chunks, shards, dims, attrs) in layouts.items():
        f = zarrfiles.plan_array(name, arr, chunks, shards, dims, attrs)
        if f is None:
            return None
        plans.append((arr, f))
    return plans


def write_group_zarr(path: Location, group_attrs: dict, layouts: dict) -> None:
    """The shard's group written by zarr itself (``layouts``: name -> (array, chunks,
    shards, dimension names, attributes)); :mod:`~datafactory.io.zarrfiles` writes the
    same files faster, for local shards."""
    group = zarr.open_group(
        store=zarr_store(path, read_only=False),
        mode="w",
        zarr_format=3,
        attributes=group_attrs,
    )
    for name, (arr, chunks, shards, dims, attrs) in layouts.items():
        group.create_array(
            name, data=arr, chunks=chunks, shards=shards, dimension_names=dims, attributes=attrs
        )


def read_manifest(manifest_path: Location) -> dict | None:
    try:
        return json.loads(manifest_path.read_text())
    except FileNotFoundError:
        return None
    except (json.JSONDecodeError, OSError) as exc:
        raise ShardError(f"{manifest_path}: unreadable shard manifest: {exc}") from exc


def open_shard(shards_dir: Location, shard_id: int) -> zarr.Group:
    final, manifest_path = shard_paths(shards_dir, shard_id)
    if not manifest_path.exists():
        raise ShardError(f"{final}: shard is not complete (no {manifest_path.name})")
    return open_group(final)


def open_group(path: Location) -> zarr.Group:
    """A finished shard's Zarr group, read-only, local or remote."""
    return zarr.open_group(store=zarr_store(path), mode="r")


def checksum_problems(shard_path: Location, record: dict) -> list[str]:
    """Recompute each array's checksum; return one line per problem (empty = good)."""
    problems: list[str] = []
    try:
        group = open_group(shard_path)
    except Exception as exc:  # noqa: BLE001 - any failure to open is a bad shard
        return [f"cannot open group: {exc}"]
    present = set(group.array_keys())
    for name, entry in sorted(record.get("arrays", {}).items()):
        if name not in present:
            problems.append(f"array {name!r} is missing")
            continue
        try:
            arr = read_array(group, name)
        except Exception as exc:  # noqa: BLE001 - a corrupt chunk fails to decode
            problems.append(f"array {name!r}: a chunk cannot be read ({type(exc).__name__}: {exc})")
            continue
        got = array_checksum(np.asarray(arr))
        if got != entry["checksum"]:
            problems.append(
                f"array {name!r}: checksum mismatch (expected {entry['checksum'][:19]}..., got {got[:19]}...)"
            )
    return problems
