"""PNG + JSON per sample, as Kubric lays out a scene: ``{split}/KEY/`` holds

- ``rgba_00000.png``: the colour image (8-bit RGB);
- ``depth_00000.png``: 16-bit depth in **millimetres** along the pixel ray (Kubric's own
  depth is also distance to the camera centre), 0 = no hit; a hit nearer than 1 mm reads
  1, one farther than 65.535 m reads 65535 (``metadata.json`` counts them);
- ``candidate_KK_00000.png``: each candidate's painted view, when the run stored them;
- ``metadata.json``: the camera (``K``, size, conventions), ``T_world_cam``, the labels
  (Goto, Lookat, each candidate's pixel, validity, unseen count and centroid), the scene
  and the key, shard and index the sample came from (NaN as null).
"""

from __future__ import annotations

import numpy as np

from datafactory.export.base import ShardSamples, json_bytes, jsonable, png_bytes
from datafactory.io.schema import SCHEMA

DEPTH_SCALE_M = 0.001
"""Metres per unit of the 16-bit depth PNG."""
DEPTH_MAX = 65535


def depth_mm(depth_m: np.ndarray) -> tuple[np.ndarray, int, int]:
    """((H, W) uint16 millimetres, hits clipped up to 1 mm, hits clipped down to 65535)."""
    d = np.asarray(depth_m, np.float64)
    hit = d > 0
    mm = np.rint(d * 1000.0)  # float64: the nearest millimetre
    near = int((hit & (mm < 1)).sum())
    far = int((hit & (mm > DEPTH_MAX)).sum())
    out = np.where(hit, np.clip(mm, 1, DEPTH_MAX), 0).astype(np.uint16)
    return out, near, far


class KubricExporter:
    name = "kubric"
    version = 1

    def shard_files(self, shard: ShardSamples) -> dict[str, bytes]:
        files: dict[str, bytes] = {}
        for i in range(shard.n):
            key, smp = shard.key(i), shard.sample(i)
            folder = f"{shard.split}/{key}"
            files[f"{folder}/rgba_00000.png"] = png_bytes(smp["rgb"])
            mm, near, far = depth_mm(smp["depth"])
            files[f"{folder}/depth_00000.png"] = png_bytes(mm)
            meta: dict = {
                "key": key,
                "shard_id": shard.shard_id,
                "index": i,
                "split": shard.split,
                "scene_id": shard.scene_id,
                "camera": {
                    **(shard.attrs.get("camera") or {}),
                    "K": jsonable(smp["intrinsics"]),
                    "T_world_cam": jsonable(smp["pose"]),
                },
                "depth": {
                    "file": "depth_00000.png",
                    "units": "mm",
                    "scale_m": DEPTH_SCALE_M,
                    "meaning": SCHEMA["depth"].description,
                    "no_hit": 0,
                    "clipped_near": near,
                    "clipped_far": far,
                },
                "rgb": {"file": "rgba_00000.png", "meaning": SCHEMA["rgb"].description},
            }
            if "goto" in smp:
                k = len(smp["candidate_pixels"])
                meta["labels"] = {
                    **(shard.attrs.get("labels") or {}),
                    "goto": jsonable(smp["goto"]),
                    "lookat": jsonable(smp["lookat"]),
                    "non_exposing": bool(smp["non_exposing"]),
                    "candidates": [
                        {
                            "pixel": jsonable(smp["candidate_pixels"][j]),
                            "valid": bool(smp["candidate_valid"][j]),
                            "unseen_count": int(smp["unseen_count"][j]),
                            "unseen_centroid": jsonable(smp["unseen_centroid"][j]),
                        }
                        for j in range(k)
                    ],
                }
                if "blocked" in smp:
                    meta["labels"]["blocked"] = bool(smp["blocked"])
            if "candidate_rgb" in smp:
                for j, img in enumerate(smp["candidate_rgb"]):
                    files[f"{folder}/candidate_{j:02d}_00000.png"] = png_bytes(img)
            files[f"{folder}/metadata.json"] = json_bytes(meta)
        return files


EXPORTER = KubricExporter()
