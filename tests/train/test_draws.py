"""Training draws through ``rng_for`` as every stage does: each generator is the one its
documented spawn key names, and the same seed gives the same model."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from datafactory.seeding import Stage  # noqa: E402
from datafactory.train.build import init_model  # noqa: E402
from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.draws import Slot, augment_rng, torch_seed, train_rng  # noqa: E402


def by_key(seed: int, *key: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def test_each_draw_is_the_generator_of_its_spawn_key():
    assert np.array_equal(
        train_rng(7, Slot.ORDER, 3).random(5), by_key(7, Stage.TRAIN, 3, Slot.ORDER).random(5)
    )
    assert np.array_equal(
        train_rng(7, Slot.SUBSET).random(5), by_key(7, Stage.TRAIN, 0, Slot.SUBSET).random(5)
    )
    assert np.array_equal(
        augment_rng(7, 2, 41).random(5), by_key(7, Stage.TRAIN_AUGMENT, 2, 41).random(5)
    )


def test_the_slots_never_move():
    """Renumbering a slot would change every trained model."""
    assert {s.name: int(s) for s in Slot} == {"SPLIT": 1, "SUBSET": 2, "INIT": 3, "ORDER": 4}
    assert (int(Stage.TRAIN), int(Stage.TRAIN_AUGMENT)) == (7, 8)


def test_the_same_seed_draws_the_same_weights_and_another_seed_others():
    cfg = TrainSection(size="lite", seed=3)
    a, b = init_model(cfg).state_dict(), init_model(cfg).state_dict()
    assert all(torch.equal(v, b[k]) for k, v in a.items())
    other = init_model(cfg.model_copy(update={"seed": 4})).state_dict()
    assert any(not torch.equal(v, other[k]) for k, v in a.items() if v.is_floating_point())
    assert torch_seed(3) != torch_seed(4) and 0 <= torch_seed(3) < 2**63
