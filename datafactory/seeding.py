"""Every random draw comes from (run seed, stage, shard, sample): order- and retry-proof."""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class Stage(IntEnum):
    """Stable stage ids for seed spawn keys. Never renumber: it changes every dataset."""

    SCENE = 1
    POSES = 2
    CAPTURE = 3
    LABELS = 4
    AUDIT = 5
    FLIGHTS = 6
    TRAIN = 7
    """Training's run-wide draws: ``(TRAIN, epoch, slot)``, epoch 0 before the first."""
    TRAIN_AUGMENT = 8
    """Training's augmentations: ``(TRAIN_AUGMENT, epoch, sample index)``."""


def seed_tuple(
    run_seed: int, stage: Stage, shard_id: int, sample_id: int
) -> tuple[int, int, int, int]:
    return (int(run_seed), int(stage), int(shard_id), int(sample_id))


def rng_for(run_seed: int, stage: Stage, shard_id: int, sample_id: int = 0) -> np.random.Generator:
    """The generator for one unit of work.

    ``np.random.default_rng(SeedSequence(run_seed, spawn_key=(stage, shard, sample)))``
    """
    ss = np.random.SeedSequence(
        int(run_seed), spawn_key=(int(stage), int(shard_id), int(sample_id))
    )
    return np.random.default_rng(ss)
