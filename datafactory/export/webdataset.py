"""WebDataset: one tar per shard, ``{split}-shard-NNNNN.tar``, of ``KEY.EXT`` files.

Each sample (key ``sSSSSS_iIIIIII``) is ``KEY.rgb.png``, ``KEY.json`` (its key, shard,
index, split, scene, and each array's units and meaning) and ``KEY.NAME.npy`` for every
other array, depth (float32 metres, 0 = no hit) included, exactly as stored; an array kept
once per shard (intrinsics, candidate pixels) is in every sample. The tar is byte-for-byte
reproducible (sorted members, mtime 0, no owner), so a resumed export equals a fresh one.

>>> import webdataset as wds                                    # doctest: +SKIP
>>> ds = wds.WebDataset("export/webdataset/train-shard-{00000..00007}.tar").decode()  # doctest: +SKIP
>>> s = next(iter(ds)); s["rgb.png"].shape, s["depth.npy"].dtype  # doctest: +SKIP
"""

from __future__ import annotations

import io
import tarfile

from datafactory.export.base import ShardSamples, json_bytes, npy_bytes, png_bytes
from datafactory.io.schema import SCHEMA


def tar_bytes(members: list[tuple[str, bytes]]) -> bytes:
    """An uncompressed tar of ``(name, data)`` members in this order, reproducibly."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for name, data in members:
            info = tarfile.TarInfo(name)
            info.size, info.mtime, info.mode = len(data), 0, 0o644
            info.uid = info.gid = 0
            info.uname = info.gname = ""
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


class WebDatasetExporter:
    name = "webdataset"
    version = 1

    def shard_files(self, shard: ShardSamples) -> dict[str, bytes]:
        members: list[tuple[str, bytes]] = []
        for i in range(shard.n):
            key, smp = shard.key(i), shard.sample(i)
            meta = {
                "key": key,
                "shard_id": shard.shard_id,
                "index": i,
                "split": shard.split,
                "scene_id": shard.scene_id,
                "arrays": {
                    k: SCHEMA[k].attrs() | {"dtype": str(smp[k].dtype)}
                    for k in sorted(smp)
                    if k in SCHEMA
                },
                "camera": shard.attrs.get("camera"),
                "labels": shard.attrs.get("labels"),
            }
            members.append((f"{key}.json", json_bytes(meta)))
            for k in sorted(smp):
                if k == "rgb":
                    members.append((f"{key}.rgb.png", png_bytes(smp[k])))
                else:
                    members.append((f"{key}.{k}.npy", npy_bytes(smp[k])))
        return {f"{shard.split}-shard-{shard.shard_id:05d}.tar": tar_bytes(members)}


EXPORTER = WebDatasetExporter()
