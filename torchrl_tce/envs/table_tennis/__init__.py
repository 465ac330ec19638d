"""Table tennis 4D task (a Barrett WAM returns a served ball onto a goal) as a gymnasium env.

Importing this package registers the gymnasium ids (at most 350 steps each)::

    torchrl_tce/TableTennis4D-v0       (the arm starts at rest in a fixed pose)
    torchrl_tce/TableTennisRndInit-v0  (perturbed initial joints: the paper's variant)

Example:
    >>> import gymnasium as gym
    >>> import torchrl_tce.envs.table_tennis  # noqa: F401  (registers the ids)
    >>> env = gym.make("torchrl_tce/TableTennisRndInit-v0")
    >>> env.unwrapped.random_init, env.unwrapped.max_episode_steps
    (True, 350)
"""

from __future__ import annotations

import gymnasium as gym

from torchrl_tce.envs.table_tennis.env import TableTennisEnv, serve_is_valid

__all__ = ["TABLE_TENNIS_ENV_IDS", "TableTennisEnv", "register_table_tennis_envs", "serve_is_valid"]

TABLE_TENNIS_ENV_IDS = ("torchrl_tce/TableTennis4D-v0", "torchrl_tce/TableTennisRndInit-v0")


def register_table_tennis_envs() -> None:
    """Register the table tennis ids with gymnasium (idempotent)."""
    for env_id, random_init in zip(TABLE_TENNIS_ENV_IDS, (False, True)):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="torchrl_tce.envs.table_tennis.env:TableTennisEnv",
                kwargs={"random_init": random_init},
                max_episode_steps=350,
            )


register_table_tennis_envs()
