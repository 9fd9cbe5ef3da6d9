"""Parquet for Hugging Face ``datasets``: one file per shard, ``{split}-shard-NNNNN.parquet``.

A row per sample: ``key``, ``shard_id``, ``index``, then every array as the dataset card's
features say (:func:`datafactory.io.card.hf_features`): RGB as an ``Image`` (PNG bytes),
depth and the other arrays as fixed-length lists (of rows, for a matrix: float32 metres
for depth, exactly as stored). The features ride in the file's ``huggingface``
schema metadata, so ``datasets`` decodes them without a loading script:

>>> from datasets import load_dataset                             # doctest: +SKIP
>>> ds = load_dataset("parquet", data_dir="export/parquet")       # doctest: +SKIP
>>> ds["train"][0]["rgb"]  # a PIL image                          # doctest: +SKIP
"""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np

from datafactory.errors import DatafactoryError
from datafactory.export.base import ShardSamples, png_bytes
from datafactory.io.card import hf_features
from datafactory.io.schema import SCHEMA


def _pyarrow() -> Any:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise DatafactoryError(
            "--to parquet needs pyarrow: pip install 'datafactory[export]'"
        ) from None
    return pa, pq


def _column(pa: Any, feature: dict, values: list[np.ndarray]) -> Any:
    """One column of a shard: ``values`` (one per row) as the Arrow storage of ``feature``."""
    t = feature["_type"]
    image = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    if t == "Image":
        return pa.array([{"bytes": png_bytes(v), "path": None} for v in values], type=image)
    if t == "List" and feature["feature"]["_type"] == "Image":
        rows = [[{"bytes": png_bytes(img), "path": None} for img in v] for v in values]
        return pa.array(rows, type=pa.list_(image))
    stacked = np.stack(values) if values else np.zeros((0,))
    if t == "Value":
        return pa.array(stacked.reshape(len(values)))
    col = pa.array(stacked.reshape(-1))
    for length in reversed(stacked.shape[1:]):
        col = pa.FixedSizeListArray.from_arrays(col, int(length))
    return col


class ParquetExporter:
    name = "parquet"
    version = 1

    def shard_files(self, shard: ShardSamples) -> dict[str, bytes]:
        pa, pq = _pyarrow()
        shapes = {k: {"shape": list(a.shape)} for k, a in shard.arrays.items() if k in SCHEMA}
        features = hf_features(shapes)
        n = shard.n
        cols: dict[str, Any] = {
            "key": pa.array([shard.key(i) for i in range(n)], pa.string()),
            "shard_id": pa.array(np.full(n, shard.shard_id, np.int32)),
            "index": pa.array(np.arange(n, dtype=np.int32)),
        }
        for name, feat in features.items():
            if name in cols:
                continue
            a = shard.arrays[name]
            values = [a[i] for i in range(n)] if name in shard.per_sample else [a] * n
            cols[name] = _column(pa, feat, values)
        meta = {"huggingface": json.dumps({"info": {"features": features}}, sort_keys=True)}
        table = pa.table(cols).replace_schema_metadata(meta)
        buf = io.BytesIO()
        pq.write_table(table, buf, row_group_size=max(n, 1))
        return {f"{shard.split}-shard-{shard.shard_id:05d}.parquet": buf.getvalue()}


EXPORTER = ParquetExporter()
