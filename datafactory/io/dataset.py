"""Reading a finished dataset: ``datafactory.open_dataset(DIR)``."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import zarr

from datafactory.io.location import Location
from datafactory.io.rundir import RunDir
from datafactory.io.shard import SHARD_LEVEL_ARRAYS, read_array


class Dataset:
    """A finished run directory.

    >>> ds = open_dataset("out/smoke")          # doctest: +SKIP
    >>> len(ds), ds.arrays                       # doctest: +SKIP
    >>> sample = ds[0]; sample["rgb"].shape      # doctest: +SKIP
    >>> depth = ds.array("depth")                # (N, H, W) over all shards  # doctest: +SKIP
    """

    def __init__(self, root: str | Location | RunDir) -> None:
        self.run_dir = RunDir.at(root)
        self.root = self.run_dir.root
        self.index = self.run_dir.read_index()
        self.manifest: dict = self.index["manifest"]
        self._groups = self.run_dir.shard_groups(self.index)
        self._sizes = [int(s["samples"]) for s in self.index["shards"]]
        self._offsets = np.concatenate([[0], np.cumsum(self._sizes)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self._offsets[-1])

    @property
    def shards(self) -> list[zarr.Group]:
        return list(self._groups)

    @property
    def arrays(self) -> list[str]:
        """Names of the per-sample arrays (first axis = sample)."""
        g = self._groups[0]
        return sorted(k for k in g.array_keys() if k not in SHARD_LEVEL_ARRAYS)

    @property
    def intrinsics(self) -> np.ndarray:
        return read_array(self._groups[0], "intrinsics")

    def shard_array(self, name: str, shard: int = 0) -> np.ndarray:
        """An array stored once per shard (``intrinsics``, ``candidate_pixels``)."""
        return read_array(self._groups[shard], name)

    def scene_path(self, scene_id: int) -> Location:
        return self.root / self.index["scenes"][str(scene_id)]

    def _locate(self, i: int) -> tuple[int, int]:
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} out of range for a dataset of {len(self)}")
        s = int(np.searchsorted(self._offsets, i, side="right") - 1)
        return s, i - int(self._offsets[s])

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        return self.get(i)

    def get(self, i: int, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray]:
        """Sample ``i``'s arrays ``names`` (all of them by default): reading only those
        a caller needs reads only their chunks."""
        s, j = self._locate(i)
        g = self._groups[s]
        return {k: read_array(g, k, j) for k in (self.arrays if names is None else names)}

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        for i in range(len(self)):
            yield self[i]

    def array(self, name: str) -> np.ndarray:
        """One array over all shards, concatenated along the sample axis."""
        if name not in self._groups[0].array_keys():
            raise KeyError(f"no array {name!r}; have {self.arrays}")
        return np.concatenate([read_array(g, name) for g in self._groups])


def open_dataset(root: str | Location | RunDir) -> Dataset:
    return Dataset(root)
