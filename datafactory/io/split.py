"""The dataset's split by scene: every sample of a scene on the same side, train or
validation.

One function draws a split (:func:`draw_split`); who asks passes the generator. The
canonical split is the dataset's own (:func:`scene_split`, from the run seed): the run
index records it (``"split": {"train": [...], "validation": [...]}``), the dataset card
and every export read it there (:func:`split_of`), and training uses it
(:func:`recorded_split`). Only a run whose index records none (made before the index
recorded one) is split by training itself, with the same function from ``[train] seed``
and ``val_fraction`` (:func:`datafactory.train.data.split_scenes`).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from datafactory.errors import ShardError
from datafactory.io.rundir import INDEX
from datafactory.seeding import Stage, rng_for

VALIDATION_FRACTION = 0.15
"""Share of the scenes (rounded, at least one, never all) the split puts in validation."""
SPLIT_SAMPLE = 3
"""The sample id of the scene split's draw in its ``(Stage.SCENE, 0, SPLIT_SAMPLE)`` spawn key
(1 is a shard's scene draw, 2 a scene check)."""


def draw_split(
    scene_ids: Iterable[int], val_fraction: float, rng: np.random.Generator
) -> tuple[list[int], list[int]]:
    """(train scene ids, validation scene ids), both sorted: a permutation of the n
    distinct scenes from ``rng``, its first round(``val_fraction`` x n) (at least 1, at
    most n - 1) in validation."""
    uniq = np.unique(np.asarray(list(scene_ids), np.int64))
    if len(uniq) < 2:
        raise ShardError(
            f"the run has {len(uniq)} scene(s): a split by scene needs at least 2 "
            "(set [scenes] count >= 2; 20 or more gives a meaningful validation set)"
        )
    n_val = min(len(uniq) - 1, max(1, int(round(val_fraction * len(uniq)))))
    perm = rng.permutation(uniq)
    return sorted(int(s) for s in perm[n_val:]), sorted(int(s) for s in perm[:n_val])


def scene_split(seed: int, scene_ids: list[int]) -> dict[str, list[int]] | None:
    """The dataset's split, as the run index records it: ``{"train": [...], "validation":
    [...]}`` (sorted scene ids), :data:`VALIDATION_FRACTION` of the scenes in validation,
    drawn from the run seed's ``(Stage.SCENE, 0, SPLIT_SAMPLE)``; None for fewer than 2
    scenes (no split by scene is possible)."""
    if len(set(int(s) for s in scene_ids)) < 2:
        return None
    rng = rng_for(seed, Stage.SCENE, 0, SPLIT_SAMPLE)
    train, val = draw_split(scene_ids, VALIDATION_FRACTION, rng)
    return {"train": train, "validation": val}


def split_of(index: dict, scene_id: int) -> str:
    """The split (``train``/``validation``) a scene's samples belong to (all: ``train``)."""
    split = index.get("split") or {}
    return "validation" if int(scene_id) in split.get("validation", []) else "train"


def recorded_split(index: dict, scenes: np.ndarray) -> tuple[list[int], list[int]] | None:
    """(train scene ids, validation scene ids) of the split the run index records, limited
    to the scenes that have samples (``scenes``: any array of scene ids); None when it
    records none. A :class:`ShardError` when a scene is on both sides or a side is empty."""
    split = index.get("split")
    if not (isinstance(split, dict) and "train" in split and "validation" in split):
        return None
    present = set(int(s) for s in np.unique(scenes))
    train = sorted(int(s) for s in split["train"] if int(s) in present)
    val = sorted(int(s) for s in split["validation"] if int(s) in present)
    if set(train) & set(val):
        raise ShardError(
            f"{INDEX} split: scenes {sorted(set(train) & set(val))} are in both "
            "train and validation"
        )
    if not train or not val:
        raise ShardError(
            f"{INDEX} split: {len(train)} train and {len(val)} validation scenes "
            "have samples; both need at least one"
        )
    return train, val
