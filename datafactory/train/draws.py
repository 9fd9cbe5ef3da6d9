"""Every random draw of training, through :func:`datafactory.seeding.rng_for` as every
other stage's, from ``[train] seed``: the same in any worker, in any order, and after a
resume.

=============================  ====================================================
spawn key                      draws
=============================  ====================================================
``(TRAIN, 0, SPLIT)``          the seeded scene split (a run without its own split)
``(TRAIN, 0, SUBSET)``         the ``train_samples`` subset of the training pool
``(TRAIN, 0, INIT)``           the seed of torch's generator for the initial weights
``(TRAIN, e, ORDER)``          epoch e's sample order
``(TRAIN_AUGMENT, e, i)``      sample i's crop and flip in epoch e
=============================  ====================================================
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np

from datafactory.seeding import Stage, rng_for


class Slot(IntEnum):
    """The sample id of each of ``Stage.TRAIN``'s draws. Never renumber: it changes every
    trained model."""

    SPLIT = 1
    SUBSET = 2
    INIT = 3
    ORDER = 4


def train_rng(seed: int, slot: Slot, epoch: int = 0) -> np.random.Generator:
    """The generator of one of training's run-wide draws (epoch 0: before the first)."""
    return rng_for(seed, Stage.TRAIN, epoch, slot)


def augment_rng(seed: int, epoch: int, index: int) -> np.random.Generator:
    """The generator of sample ``index``'s augmentation in epoch ``epoch``."""
    return rng_for(seed, Stage.TRAIN_AUGMENT, epoch, index)


def torch_seed(seed: int) -> int:
    """The seed for ``torch.manual_seed`` before the weights are drawn."""
    return int(train_rng(seed, Slot.INIT).integers(2**63))
