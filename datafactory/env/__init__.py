"""Gymnasium environments over the factory's scenes.

Importing this package registers :data:`ENV_ID`, so::

    import gymnasium
    import datafactory.env  # noqa: F401  (registers datafactory/Explore-v0)

    env = gymnasium.make("datafactory/Explore-v0", manifest="manifests/flights-smoke.toml")

works; ``gymnasium.make("datafactory.env:datafactory/Explore-v0", ...)`` imports it
itself. The environment is :class:`~datafactory.env.explore.ExplorationEnv`; N of them in
one process, their captures rendered in batched calls, are
:class:`~datafactory.env.vector.ExplorationVectorEnv`::

    envs = gymnasium.make_vec("datafactory/Explore-v0", num_envs=32,
                              vectorization_mode="vector_entry_point", manifest=...)
"""

from __future__ import annotations

from gymnasium.envs.registration import register, registry

from datafactory.env.explore import REWARDS, ExplorationEnv, command_action, default_out

ENV_ID = "datafactory/Explore-v0"

if ENV_ID not in registry:  # a second import (or a reload) must not register it twice
    register(
        id=ENV_ID,
        entry_point="datafactory.env.explore:ExplorationEnv",
        vector_entry_point="datafactory.env.vector:ExplorationVectorEnv",
    )

__all__ = ["ENV_ID", "REWARDS", "ExplorationEnv", "command_action", "default_out"]
