"""The scene split is one function: the dataset's split (run seed) and training's own (for a
run whose index records none, ``[train] seed``) are both :func:`draw_split`, and neither
changed when they became one (the values below are those of the two functions before)."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.errors import ShardError
from datafactory.io.split import (
    SPLIT_SAMPLE,
    VALIDATION_FRACTION,
    draw_split,
    recorded_split,
    scene_split,
)
from datafactory.seeding import Stage, rng_for


def test_the_datasets_split_is_the_one_function_from_the_run_seed():
    ids = list(range(20))
    rng = rng_for(9, Stage.SCENE, 0, SPLIT_SAMPLE)
    train, val = draw_split(ids, VALIDATION_FRACTION, rng)
    assert scene_split(9, ids) == {"train": train, "validation": val}
    assert val == [2, 4, 7]  # as the dataset card's function drew it
    assert scene_split(0, [0, 1, 2, 3]) == {"train": [0, 1, 2], "validation": [3]}
    assert scene_split(0, [5]) is None


def test_trainings_own_split_is_the_one_function_from_the_train_seed():
    train = pytest.importorskip("datafactory.train.data")
    scenes = np.repeat(np.arange(10, dtype=np.int32), 2)
    assert train.split_scenes(scenes, 0.3, 5) == ([0, 1, 2, 4, 6, 7, 8], [3, 5, 9])


def test_a_split_needs_two_scenes_and_keeps_one_on_each_side():
    with pytest.raises(ShardError, match="at least 2"):
        draw_split([3, 3, 3], 0.5, np.random.default_rng(0))
    train, val = draw_split([0, 1], 0.99, np.random.default_rng(0))
    assert len(train) == len(val) == 1


def test_the_recorded_split_is_limited_to_the_scenes_with_samples():
    index = {"split": {"train": [0, 1, 3], "validation": [2, 4]}}
    assert recorded_split(index, np.array([0, 1, 2, 3])) == ([0, 1, 3], [2])
    assert recorded_split({}, np.array([0, 1])) is None
    with pytest.raises(ShardError, match="both need at least one"):
        recorded_split(index, np.array([0, 1]))
