"""A local shard's Zarr v3 files written directly: byte for byte what zarr writes.

``zarr.Group.create_array`` costs ~2.5 ms an array on a 2-core machine (metadata parsing
and validation, a round trip to zarr's event-loop thread for every store call, a thread
hop per codec), while the array's own work, zstd over one 224x224 image, is ~0.03 ms; a
shard has ~13 arrays, so that overhead was ~4 ms of a ~27 ms sample. Here:

- every ``zarr.json`` is zarr's own: made by zarr on a ``MemoryStore`` once per layout
  (shape, dtype, chunks, shards, names, attributes) and process, then cached;
- the chunk files are encoded with the codecs that metadata names, read back from it:
  ``bytes`` (little-endian) then ``zstd``, or ``sharding_indexed`` around them with a
  ``bytes`` + ``crc32c`` index at the end; a chunk whose bytes are all zero equals the
  fill value (zarr compares floats' bit patterns against 0.0) and is not written, as
  zarr's ``write_empty_chunks=False`` does not;
- only layouts of one chunk, or of one shard split into one-sample chunks along the
  first axis, are written here (every layout :mod:`datafactory.io.shard` makes of a
  non-empty array); :func:`plan_group` answers None for anything else, and the caller
  writes the shard with zarr.

tests/io/test_zarrfiles.py checks that every file equals the one zarr writes.
"""

from __future__ import annotations

import functools
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MAX_UINT_64 = np.uint64(2**64 - 1)
"""A shard index's (offset, length) of a chunk that is not stored."""


@dataclass(frozen=True)
class ArrayFiles:
    """How one array is written: its ``zarr.json`` and its chunks' codec."""

    name: str
    meta: bytes
    zstd_level: int
    zstd_checksum: bool
    sharded: bool


def _json_key(obj: object) -> str:
    # not sorted: zarr writes the attributes in their order, so the order is part of the key
    return json.dumps(obj)


@functools.lru_cache(maxsize=64)
def group_meta(attrs_json: str) -> bytes:
    """The group's ``zarr.json``, as zarr writes it."""
    import zarr
    from zarr.storage import MemoryStore

    store = MemoryStore()
    zarr.open_group(store=store, mode="w", zarr_format=3, attributes=json.loads(attrs_json))
    return _stored(store, "zarr.json")


@functools.lru_cache(maxsize=512)
def array_meta(
    shape: tuple[int, ...],
    dtype: str,
    chunks: tuple[int, ...],
    shards: tuple[int, ...] | None,
    dims: tuple[str, ...] | None,
    attrs_json: str,
) -> bytes:
    """An array's ``zarr.json``, as ``Group.create_array`` writes it for these arguments."""
    import zarr
    from zarr.storage import MemoryStore

    store = MemoryStore()
    group = zarr.open_group(store=store, mode="w", zarr_format=3)
    group.create_array(
        "a",
        shape=shape,
        dtype=np.dtype(dtype),
        chunks=chunks,
        shards=shards,
        dimension_names=dims,
        attributes=json.loads(attrs_json),
    )
    return _stored(store, "a/zarr.json")


def _stored(store, key: str) -> bytes:
    from zarr.core.buffer import default_buffer_prototype
    from zarr.core.sync import sync

    buf = sync(store.get(key, prototype=default_buffer_prototype()))
    assert buf is not None
    return buf.to_bytes()


def _zstd(codecs: list) -> tuple[int, bool] | None:
    """(level, checksum) when ``codecs`` are ``bytes`` (little-endian or byte-sized) then
    ``zstd``; else None."""
    if len(codecs) != 2 or codecs[0].get("name") != "bytes" or codecs[1].get("name") != "zstd":
        return None
    if codecs[0].get("configuration", {"endian": "little"}) != {"endian": "little"}:
        return None
    cfg = codecs[1].get("configuration", {})
    if set(cfg) != {"level", "checksum"}:
        return None
    return int(cfg["level"]), bool(cfg["checksum"])


_INDEX_CODECS = [{"name": "bytes", "configuration": {"endian": "little"}}, {"name": "crc32c"}]


def plan_array(
    name: str,
    arr: np.ndarray,
    chunks: tuple[int, ...],
    shards: tuple[int, ...] | None,
    dims: tuple[str, ...] | None,
    attrs: dict,
) -> ArrayFiles | None:
    """How ``arr`` is written here, or None when this module does not write its layout."""
    if sys.byteorder != "little" or arr.dtype.kind not in "biuf" or not arr.dtype.isnative:
        return None
    if arr.size == 0 or arr.ndim == 0:
        return None
    meta = array_meta(
        tuple(arr.shape), arr.dtype.str, tuple(chunks), shards, dims, _json_key(attrs)
    )
    m = json.loads(meta)
    outer = m["chunk_grid"]["configuration"]["chunk_shape"]
    if (
        m["chunk_grid"].get("name") != "regular"
        or outer != list(arr.shape)
        or m["chunk_key_encoding"] != {"name": "default", "configuration": {"separator": "/"}}
        or m.get("storage_transformers", []) != []
        or m["fill_value"] not in (0, False)  # 0.0 == 0 and False == 0 too; not "NaN"
    ):
        return None
    codecs = m["codecs"]
    sharded = len(codecs) == 1 and codecs[0].get("name") == "sharding_indexed"
    if sharded:
        cfg = codecs[0]["configuration"]
        if (
            cfg["chunk_shape"] != [1, *arr.shape[1:]]
            or cfg["index_codecs"] != _INDEX_CODECS
            or cfg["index_location"] != "end"
        ):
            return None
        codecs = cfg["codecs"]
    z = _zstd(codecs)
    if z is None:
        return None
    return ArrayFiles(name, meta, z[0], z[1], sharded)


@functools.lru_cache(maxsize=8)
def _zstd_codec(level: int, checksum: bool):
    from numcodecs.zstd import Zstd  # zarr's ZstdCodec encodes with this very codec

    return Zstd(level=level, checksum=checksum)


def _encoded(chunk: np.ndarray, f: ArrayFiles) -> bytes | None:
    """One chunk's stored bytes, or None when it is the fill value (not stored)."""
    raw = np.ascontiguousarray(chunk).reshape(-1).view(np.uint8)
    if not raw.any():
        return None
    return bytes(_zstd_codec(f.zstd_level, f.zstd_checksum).encode(raw))


def _sharded(arr: np.ndarray, f: ArrayFiles) -> bytes | None:
    """The shard file of ``arr``: its one-sample chunks in order (Morton order over a grid
    that only varies along the first axis is that axis's order), then the index of
    (offset, length) uint64 pairs and its crc32c."""
    import google_crc32c

    index = np.full((len(arr), 2), MAX_UINT_64, dtype="<u8")
    parts: list[bytes] = []
    offset = 0
    for i in range(len(arr)):
        b = _encoded(arr[i], f)
        if b is None:
            continue
        index[i] = offset, len(b)
        parts.append(b)
        offset += len(b)
    if not parts:
        return None
    index_bytes = index.tobytes()
    crc = np.uint32(google_crc32c.value(index_bytes)).astype("<u4").tobytes()
    return b"".join(parts) + index_bytes + crc


def write_array(root: Path, arr: np.ndarray, f: ArrayFiles) -> None:
    """``arr``'s ``zarr.json`` and its one chunk (or shard) file under ``root / f.name``."""
    d = root / f.name
    data = _sharded(arr, f) if f.sharded else _encoded(arr, f)
    d.mkdir()
    (d / "zarr.json").write_bytes(f.meta)
    if data is not None:
        key = d.joinpath("c", *("0",) * arr.ndim)
        key.parent.mkdir(parents=True)
        key.write_bytes(data)


def write_group(root: Path, attrs: dict, arrays: list[tuple[np.ndarray, ArrayFiles]]) -> None:
    """A new directory ``root``: the group (``attrs``) and every array with its plan
    (:func:`plan_array`)."""
    os.makedirs(root)
    (root / "zarr.json").write_bytes(group_meta(_json_key(attrs)))
    for arr, f in arrays:
        write_array(root, arr, f)
