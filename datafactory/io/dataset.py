"""Reading a finished dataset: ``datafactory.open_dataset(DIR)``."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import overload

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

    @overload
    def __getitem__(self, i: int) -> dict[str, np.ndarray]: ...

    @overload
    def __getitem__(self, i: slice) -> Samples: ...

    def __getitem__(self, i: int | slice) -> dict[str, np.ndarray] | Samples:
        """Sample ``i`` (negative counts from the end), or a lazy :class:`Samples` view of
        a slice (nothing is read until a sample is asked for)."""
        if isinstance(i, slice):
            return Samples(self, range(len(self))[i])
        return self.get(int(i))

    def __repr__(self) -> str:
        m = self.manifest
        cam = m.get("camera", {})
        return (
            f"<datafactory Dataset {str(self.root)!r}: {len(self)} samples in "
            f"{len(self._groups)} shards, {len(self.index.get('scenes', {}))} scenes, "
            f"{cam.get('width')}x{cam.get('height')} px, labels "
            f"{m.get('labels', {}).get('method')} {m.get('labels', {}).get('mode')}; "
            f"arrays {', '.join(self.arrays)}>"
        )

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


class Samples(Sequence[dict[str, np.ndarray]]):
    """A lazy slice of a :class:`Dataset`: ``len``, indexing, slicing again, iteration."""

    def __init__(self, ds: Dataset, idx: range) -> None:
        self.ds, self.idx = ds, idx

    def __len__(self) -> int:
        return len(self.idx)

    @overload
    def __getitem__(self, i: int) -> dict[str, np.ndarray]: ...

    @overload
    def __getitem__(self, i: slice) -> Samples: ...

    def __getitem__(self, i: int | slice) -> dict[str, np.ndarray] | Samples:
        if isinstance(i, slice):
            return Samples(self.ds, self.idx[i])
        return self.ds.get(self.idx[i])

    def __repr__(self) -> str:
        r = self.idx
        return f"<{len(self)} samples of {self.ds.root} (range({r.start}, {r.stop}, {r.step}))>"


def open_dataset(root: str | Location | RunDir) -> Dataset:
    """The finished run at ``root`` (a folder or an ``s3://`` URL) as a sequence of samples."""
    return Dataset(root)
