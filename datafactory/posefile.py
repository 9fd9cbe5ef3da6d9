"""Camera poses read from a file instead of drawn (``[poses] file``): label the states a
pilot flew into (DAgger), or any trajectory a user brings.

A poses file is an ``.npz`` with

- ``pose`` (N, 4, 4) float64 T_world_cam (the convention of every pose here: x right,
  y down, z forward in the camera; :mod:`datafactory.camera`);
- ``scene_id`` (N,) int: the scene of the run each pose lies in;
- ``scenes_key`` (): :func:`scenes_key` of the manifest whose scenes those ids name, so a
  run of other scenes is refused instead of labelling poses in the wrong rooms;
- ``source`` (): a JSON string, where the poses came from (free form).

Shard ``i`` shows scene ``s`` (``[scenes] draw``, as without a file); it takes the next
``samples`` poses of scene ``s`` in file order after those of the earlier shards of ``s``,
starting again from that scene's first pose when they run out (a scene with fewer poses
than its shards ask for repeats them; ``datafactory validate`` says how many). No
generator is drawn for the poses, so the shard's seed keys have no ``poses`` entry.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datafactory.errors import ManifestError, SceneError
from datafactory.types import F64

FORMAT = "datafactory-poses/1"
ORTHONORMAL_TOL = 1e-5


def scenes_key(seed: int, scenes: dict) -> str:
    """sha256 of what makes a run's scenes (``[run] seed`` and the resolved ``[scenes]``,
    without ``draw``, which only says which shard shows which scene)."""
    sc = {k: v for k, v in scenes.items() if k != "draw"}
    blob = json.dumps({"seed": int(seed), "scenes": sc}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class PoseFile:
    """pose : (N, 4, 4) float64; scene_id : (N,) int64; scenes_key : str; source : dict."""

    pose: F64
    scene_id: np.ndarray
    scenes_key: str
    source: dict

    def __post_init__(self) -> None:
        check_poses(self.pose, self.scene_id, "poses")

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "format": np.array(FORMAT),
            "pose": np.asarray(self.pose, np.float64),
            "scene_id": np.asarray(self.scene_id, np.int64),
            "scenes_key": np.array(self.scenes_key),
            "source": np.array(json.dumps(self.source, sort_keys=True)),
        }

    def counts(self, n_scenes: int) -> np.ndarray:
        """(n_scenes,) poses per scene."""
        return np.bincount(self.scene_id, minlength=n_scenes)[:n_scenes]


def check_poses(pose: np.ndarray, scene_id: np.ndarray, where: str) -> None:
    """Raise :class:`ManifestError` unless ``pose`` is (N, 4, 4) finite rigid transforms and
    ``scene_id`` (N,) non-negative integers."""
    pose, scene_id = np.asarray(pose), np.asarray(scene_id)
    if pose.ndim != 3 or pose.shape[1:] != (4, 4) or len(pose) == 0:
        raise ManifestError(f"{where}: 'pose' must be (N, 4, 4) with N > 0, not {pose.shape}")
    if scene_id.shape != (len(pose),) or not np.issubdtype(scene_id.dtype, np.integer):
        raise ManifestError(
            f"{where}: 'scene_id' must be ({len(pose)},) integers, not {scene_id.shape} "
            f"{scene_id.dtype}"
        )
    if scene_id.min() < 0:
        raise ManifestError(f"{where}: scene_id {int(scene_id.min())} is negative")
    if not np.isfinite(pose).all():
        bad = int(np.flatnonzero(~np.isfinite(pose).reshape(len(pose), -1).all(axis=1))[0])
        raise ManifestError(f"{where}: pose {bad} is not finite")
    R = pose[:, :3, :3].astype(np.float64)
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad_rot = np.flatnonzero((err > ORTHONORMAL_TOL) | (det < 0))
    bottom = np.abs(pose[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1) > 0
    if bad_rot.size or bottom.any():
        k = int(bad_rot[0]) if bad_rot.size else int(np.flatnonzero(bottom)[0])
        raise ManifestError(
            f"{where}: pose {k} is not a rigid transform (a rotation with det +1 and a last "
            "row 0 0 0 1)"
        )


def read_pose_file(path: Path) -> PoseFile:
    """The poses file at ``path`` (:class:`ManifestError`, one line, when it is not one)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in ("pose", "scene_id", "scenes_key") if k not in z.files]
            if missing:
                raise ManifestError(
                    f"{path}: not a poses file (no {', '.join(missing)}); `datafactory poses` "
                    "writes one from flights"
                )
            pose, scene_id = z["pose"], z["scene_id"]
            key = str(z["scenes_key"])
            source = json.loads(str(z["source"])) if "source" in z.files else {}
    except (OSError, ValueError) as exc:
        raise ManifestError(f"{path}: cannot be read as a poses file ({exc})") from None
    check_poses(pose, scene_id, str(path))
    return PoseFile(pose.astype(np.float64), scene_id.astype(np.int64), key, source)


def check_against(pf: PoseFile, seed: int, scenes: dict, n_scenes: int, where: str) -> None:
    """Raise :class:`ManifestError` unless ``pf``'s poses lie in this run's scenes."""
    if pf.scenes_key != scenes_key(seed, scenes):
        raise ManifestError(
            f"{where}: its poses lie in other scenes than this manifest's ([run] seed and "
            "[scenes] must be those of the flights or run that made the file)"
        )
    if int(pf.scene_id.max()) >= n_scenes:
        raise ManifestError(
            f"{where}: scene_id {int(pf.scene_id.max())} is not one of this run's {n_scenes} scenes"
        )


def shard_rows(pf: PoseFile, shard_id: int, scene_id: int, n: int, earlier: int) -> np.ndarray:
    """(n,) int64 rows of ``pf`` shard ``shard_id`` takes: scene ``scene_id``'s poses in file
    order from the ``earlier``-th (the samples of earlier shards of that scene), cyclically."""
    rows = np.flatnonzero(pf.scene_id == scene_id)
    if rows.size == 0:
        raise SceneError(
            f"shard {shard_id}: the poses file has no pose in scene {scene_id}; "
            "give every scene poses, or fewer scenes"
        )
    return rows[(earlier + np.arange(n)) % rows.size].astype(np.int64)


def shard_poses(pf: PoseFile, shard_id: int, scene_id: int, n: int, earlier: int) -> F64:
    """(n, 4, 4) the poses of :func:`shard_rows`."""
    return pf.pose[shard_rows(pf, shard_id, scene_id, n, earlier)].copy()
