"""The loader: a ``torch.utils.data.Dataset`` over a finished run's Zarr shards.

>>> from datafactory.train.data import RunSamples, split_by_scene   # doctest: +SKIP
>>> train_idx, val_idx = split_by_scene("out/train-lite", val_fraction=0.15, seed=0)
>>> ds = RunSamples("out/train-lite", train_idx, input_wh=(112, 112), augment=True)

Random access, safe with ``num_workers > 0``: a :class:`RunSamples` holds paths and
offsets only; each process opens the shards itself on first use (open Zarr handles are
never pickled). Every random draw (the crop, the flip) comes from the generator of
(seed, epoch, sample index) (:mod:`datafactory.train.draws`), so an item is the same in
any worker, in any order.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
import zarr
from torch.utils.data import Dataset

from datafactory.errors import ShardError
from datafactory.io.location import Location
from datafactory.io.rundir import INDEX, RunDir
from datafactory.io.shard import open_group, read_array
from datafactory.io.split import draw_split, recorded_split
from datafactory.labels.weighting import weights
from datafactory.train.draws import Slot, augment_rng, train_rng
from datafactory.train.transforms import (
    MIRROR,
    CropBox,
    NetSample,
    make_net_sample,
    random_crop_box,
)

IMAGE_ARRAYS = ("rgb", "depth")
"""Read one sample at a time (one chunk of the shard's file)."""
SMALL_ARRAYS = ("goto", "lookat", "scene_id", "blocked")
"""Read whole, once per shard and process (``blocked`` by :func:`read_blocked`)."""


def candidate_targets(g: zarr.Group) -> np.ndarray:
    """(N, 9) float32 per sample: the labels' weights w = N^2 / sum N^2 of the 3 x 3
    candidates (:func:`datafactory.labels.weighting.weights`: Goto is sum w p) where the
    sample exposes; all zeros where it does not (non-exposing: the Goto is the fallback,
    no candidate) or where the shard has no ``unseen_count`` or another grid."""
    n = len(read_array(g, "goto"))
    if "unseen_count" not in g:
        return np.zeros((n, 9), np.float32)
    counts = np.asarray(read_array(g, "unseen_count"))
    if counts.ndim != 2 or counts.shape[1] != 9:
        return np.zeros((n, 9), np.float32)
    non_exp = (
        np.asarray(read_array(g, "non_exposing"), bool)
        if "non_exposing" in g
        else np.zeros(n, bool)
    )
    out = np.stack([weights(c) for c in counts]).astype(np.float32)
    out[non_exp] = 0.0
    return out


def read_index(run_dir: str | Path | Location) -> dict:
    """The run's index (:meth:`RunDir.read_index`, local or ``s3://``), or a one-line
    error when the run is not finished."""
    return RunDir.at(run_dir).read_index()


def _shard_offsets(index: dict) -> np.ndarray:
    sizes = [int(s["samples"]) for s in index["shards"]]
    return np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)


def scene_ids(run_dir: str | Path | Location) -> np.ndarray:
    """(N,) int32 scene id of every sample, in dataset order."""
    parts = [read_array(g, "scene_id") for g in RunDir.at(run_dir).shard_groups()]
    return np.concatenate(parts).astype(np.int32) if parts else np.zeros(0, np.int32)


def read_blocked(group: zarr.Group) -> np.ndarray:
    """(N,) bool: no candidate move of the sample is valid. The shard's ``blocked`` array
    where it has one; else derived from ``candidate_valid`` (N, K) bool as
    ``~candidate_valid.any(axis=1)``, the same definition, for datasets made before it."""
    if "blocked" in group:
        return read_array(group, "blocked").astype(bool)
    if "candidate_valid" not in group:
        raise ShardError(
            f"{group.store_path}: has neither 'blocked' nor 'candidate_valid' (a shard of "
            "`datafactory run` has both)"
        )
    valid = read_array(group, "candidate_valid").astype(bool)
    return np.asarray(~valid.any(axis=1), dtype=bool)


def blocked_flags(run_dir: str | Path | Location) -> np.ndarray:
    """(N,) bool :func:`read_blocked` of every sample, in dataset order."""
    parts = [read_blocked(g) for g in RunDir.at(run_dir).shard_groups()]
    return np.concatenate(parts) if parts else np.zeros(0, bool)


def run_split(
    index: dict, scenes: np.ndarray, val_fraction: float, seed: int
) -> tuple[list[int], list[int], str]:
    """(train scene ids, validation scene ids, where the split came from): the dataset's
    own split, the one its card shows, where the run index records it
    (:func:`datafactory.io.split.recorded_split`), else :func:`split_scenes`."""
    recorded = recorded_split(index, scenes)
    if recorded is not None:
        return *recorded, f"{INDEX} split"
    train, val = split_scenes(scenes, val_fraction, seed)
    return train, val, f"seeded by [train] seed, val_fraction = {val_fraction}"


def subset(indices: np.ndarray, n: int | None, seed: int) -> np.ndarray:
    """A seeded subset of ``n`` of ``indices`` (in their order; all when n is None or
    not smaller): the training pool for a dataset-size curve."""
    if n is None or n >= indices.size:
        return indices
    rng = train_rng(seed, Slot.SUBSET)
    return np.sort(rng.choice(indices, size=n, replace=False))


def split_scenes(scenes: np.ndarray, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    """(train scene ids, validation scene ids), both sorted, of a run whose index records no
    split: :func:`datafactory.io.split.draw_split` (the function that drew the dataset's)
    with ``val_fraction`` of the distinct scenes, from ``seed``'s
    (:mod:`datafactory.train.draws`)."""
    return draw_split(
        np.asarray(scenes).ravel().tolist(), val_fraction, train_rng(seed, Slot.SPLIT)
    )


def split_by_scene(
    run_dir: str | Path | Location, val_fraction: float = 0.15, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(train sample indices, validation sample indices), int64 in dataset order: every
    sample of a scene lies on the same side (:func:`split_scenes`)."""
    sid = scene_ids(run_dir)
    _, val, _ = run_split(read_index(run_dir), sid, val_fraction, seed)
    is_val = np.isin(sid, np.asarray(val))
    return np.flatnonzero(~is_val).astype(np.int64), np.flatnonzero(is_val).astype(np.int64)


class RunSamples(Dataset):
    """Samples ``indices`` (dataset order) of a finished run, ready for the networks.

    An item is a dict of tensors: ``rgb`` (3, H', W') float32 in [0, 1]; ``depth``
    (1, H', W') float32 metres along the ray, 0 = no hit; ``target`` (4,) float32
    (goto, lookat) in [-1, 1] of the input (:func:`~datafactory.train.transforms.to_unit`);
    ``blocked`` float32 () 1 where no candidate move is valid (:func:`read_blocked`);
    ``index`` int64, the sample's index in the run; ``crop`` (4,) int64, the crop this
    epoch draws (x0, y0, width, height in source pixels; the whole image without
    ``augment``) and ``flip`` bool, whether it is mirrored. (W', H') = ``input_wh``.

    With ``augment``, each item is cropped (a side fraction in [crop_min, 1]) and, with
    probability 1/2 when ``flip``, mirrored, from :func:`augment_rng` (seed, epoch, index);
    call :meth:`set_epoch` before each epoch.

    With ``cache``, a shard's image arrays are read whole the first time one of its
    samples is asked for and kept in memory (per process), so later epochs read no Zarr
    chunk: the same values as reading each sample (``[train] cache_in_memory``; about
    86 kB a sample at 128 x 96).
    """

    def __init__(
        self,
        run_dir: str | Path | Location,
        indices: np.ndarray | list[int],
        input_wh: tuple[int, int],
        augment: bool = False,
        crop_min: float = 0.9,
        flip: bool = True,
        seed: int = 0,
        cache: bool = False,
    ) -> None:
        self.run = RunDir.at(run_dir)
        self.cache = cache
        index = self.run.read_index()
        self._paths = [self.run.root / s["path"] for s in index["shards"]]
        self._offsets = _shard_offsets(index)
        self.indices = np.asarray(indices, np.int64)
        n = int(self._offsets[-1])
        if self.indices.size and (self.indices.min() < 0 or self.indices.max() >= n):
            raise ShardError(f"{run_dir}: sample indices must lie in 0..{n - 1}")
        self.input_wh = (int(input_wh[0]), int(input_wh[1]))
        self.augment, self.crop_min, self.flip, self.seed = augment, crop_min, flip, seed
        self.epoch = 0
        self._arrays: list[dict[str, zarr.Array]] | None = None
        self._small: dict[int, dict[str, np.ndarray]] = {}
        self._images: dict[int, dict[str, np.ndarray]] = {}
        self._pid = -1

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        # each worker opens the shards itself: no open Zarr handle crosses a process
        state["_arrays"], state["_small"], state["_pid"] = None, {}, -1
        state["_images"] = {}
        return state

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return int(self.indices.size)

    def _shard(self, shard: int) -> tuple[dict[str, zarr.Array], dict[str, np.ndarray]]:
        """The shard's image arrays (opened once per process) and its small per-sample
        arrays (read whole, once); with ``cache``, its images read whole too, once."""
        if self._arrays is None or self._pid != os.getpid():
            self._arrays = [{} for _ in self._paths]
            self._small, self._images, self._pid = {}, {}, os.getpid()
        arrays = self._arrays[shard]
        if not arrays:
            g = open_group(self._paths[shard])
            for name in IMAGE_ARRAYS:
                a = g[name]
                if not isinstance(a, zarr.Array):
                    raise ShardError(f"{self._paths[shard]}: {name!r} is not an array")
                arrays[name] = a
            small = {name: read_array(g, name) for name in SMALL_ARRAYS if name != "blocked"}
            small["blocked"] = read_blocked(g)
            small["candidates"] = candidate_targets(g)
            self._small[shard] = small
            if self.cache:  # the whole shard's images, once
                self._images[shard] = {name: np.asarray(arrays[name][:]) for name in IMAGE_ARRAYS}
        return arrays, self._small[shard]

    def raw(self, k: int) -> dict[str, np.ndarray]:
        """Item ``k``'s arrays exactly as its shard holds them (rgb, depth, goto, lookat,
        scene_id; and blocked, :func:`read_blocked`)."""
        i = int(self.indices[k])
        s = int(np.searchsorted(self._offsets, i, side="right") - 1)
        j = i - int(self._offsets[s])
        arrays, small = self._shard(s)
        if self.cache:  # a copy: a caller that writes into an item leaves the cache alone
            out = {name: self._images[s][name][j].copy() for name in IMAGE_ARRAYS}
        else:
            out = {name: np.asarray(arrays[name][j]) for name in IMAGE_ARRAYS}
        out.update({name: small[name][j] for name in SMALL_ARRAYS})
        return out

    def raw_blocked(self, k: int) -> bool:
        i = int(self.indices[k])
        s = int(np.searchsorted(self._offsets, i, side="right") - 1)
        return bool(self._shard(s)[1]["blocked"][i - int(self._offsets[s])])

    def _draw(self, k: int, w: int, h: int) -> tuple[CropBox, bool]:
        """Item ``k``'s crop and flip this epoch (the whole image, False without
        ``augment``)."""
        if not self.augment:
            return CropBox.whole(w, h), False
        rng = augment_rng(self.seed, self.epoch, int(self.indices[k]))
        box = random_crop_box(w, h, self.crop_min, rng)
        return box, bool(self.flip and rng.random() < 0.5)

    def _sample(self, a: dict[str, np.ndarray], box: CropBox, flip: bool) -> NetSample:
        return make_net_sample(
            a["rgb"], a["depth"], a["goto"], a["lookat"], self.input_wh, box=box, flip=flip
        )

    def net_sample(self, k: int) -> NetSample:
        """Item ``k`` cropped, rescaled and mirrored as this epoch draws it (numpy)."""
        a = self.raw(k)
        h, w = a["depth"].shape
        return self._sample(a, *self._draw(k, w, h))

    def _candidates(self, k: int) -> tuple[np.ndarray, tuple[int, int]]:
        """Item ``k``'s stored (9,) candidate weights, and (W, H) of its images."""
        i = int(self.indices[k])
        s = int(np.searchsorted(self._offsets, i, side="right") - 1)
        arrays, small = self._shard(s)
        shape = arrays["depth"].shape
        return small["candidates"][i - int(self._offsets[s])], (int(shape[2]), int(shape[1]))

    def candidate_target(self, k: int) -> np.ndarray:
        """Item ``k``'s (9,) float32 candidate weights (:func:`candidate_targets`), its grid
        mirrored when this epoch flips it (a crop keeps each candidate's ray)."""
        t, wh = self._candidates(k)
        _, flip = self._draw(k, *wh)
        return t[MIRROR] if flip else t

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        a = self.raw(k)
        h, w = a["depth"].shape
        box, flip = self._draw(k, w, h)  # drawn once for the images, the grid and the record
        s = self._sample(a, box, flip)
        t = self._candidates(k)[0]
        return {
            "rgb": torch.from_numpy(s.rgb).permute(2, 0, 1).float().div_(255.0),
            "depth": torch.from_numpy(s.depth_m)[None],
            "target": torch.from_numpy(s.target),
            "blocked": torch.tensor(float(self.raw_blocked(k)), dtype=torch.float32),
            "candidates": torch.from_numpy(np.ascontiguousarray(t[MIRROR] if flip else t)),
            "index": torch.tensor(int(self.indices[k]), dtype=torch.int64),
            "crop": torch.tensor([box.x0, box.y0, box.w, box.h], dtype=torch.int64),
            "flip": torch.tensor(flip),
        }


class JoinedSamples(Dataset):
    """Several :class:`RunSamples` as one training set (``[train] extra_runs``): part ``p``'s
    item ``k`` is item ``k - start_p`` of that part, its ``index`` made unique across the
    parts by adding ``offsets[p]`` (the sizes of the earlier parts' whole runs), so the
    first part's indices are its own run's and :func:`predict_whole`'s rows stay distinct."""

    def __init__(self, parts: list[RunSamples]) -> None:
        if not parts:
            raise ValueError("JoinedSamples needs at least one part")
        self.parts = parts
        sizes = [int(p._offsets[-1]) for p in parts]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        self._starts = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
        self.indices = np.concatenate(
            [p.indices + off for p, off in zip(parts, self.offsets, strict=True)]
        )

    @property
    def augment(self) -> bool:
        return self.parts[0].augment

    @augment.setter
    def augment(self, value: bool) -> None:
        for p in self.parts:
            p.augment = value

    def set_epoch(self, epoch: int) -> None:
        for p in self.parts:
            p.set_epoch(epoch)

    def __len__(self) -> int:
        return int(self._starts[-1])

    def _part(self, k: int) -> tuple[int, int]:
        p = int(np.searchsorted(self._starts, k, side="right") - 1)
        return p, k - int(self._starts[p])

    def raw_blocked(self, k: int) -> bool:
        p, j = self._part(k)
        return self.parts[p].raw_blocked(j)

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        p, j = self._part(int(k))
        item = self.parts[p][j]
        item["index"] = item["index"] + int(self.offsets[p])
        return item
