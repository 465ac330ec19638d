"""Box pushing task (Franka Panda with a rod end-effector) as a step-based gymnasium env.

Importing this package registers the gymnasium ids (100 steps each)::

    torchrl_tce/BoxPushingDense-v0
    torchrl_tce/BoxPushingTemporalSparse-v0
    torchrl_tce/BoxPushingTemporalSpatialSparse-v0
    torchrl_tce/BoxPushingRandomInitDense-v0
    torchrl_tce/BoxPushingRandomInitTemporalSparse-v0
    torchrl_tce/BoxPushingRandomInitTemporalSpatialSparse-v0

Example:
    >>> import gymnasium as gym
    >>> import torchrl_tce.envs.box_pushing  # noqa: F401  (registers the ids)
    >>> env = gym.make("torchrl_tce/BoxPushingDense-v0")
    >>> env.unwrapped.max_episode_steps
    100
"""

from __future__ import annotations

import gymnasium as gym

from torchrl_tce.envs.box_pushing.env import BoxPushingEnv
from torchrl_tce.envs.box_pushing.rewards import (
    REWARD_TYPES,
    box_pushing_reward,
    is_success,
    rotation_distance,
)

__all__ = [
    "BOX_PUSHING_ENV_IDS",
    "REWARD_TYPES",
    "BoxPushingEnv",
    "box_pushing_reward",
    "is_success",
    "register_box_pushing_envs",
    "rotation_distance",
]

_REWARD_SUFFIX = {
    "dense": "Dense",
    "temporal_sparse": "TemporalSparse",
    "temporal_spatial_sparse": "TemporalSpatialSparse",
}


def _env_ids() -> dict[str, dict]:
    ids = {}
    for reward_type, suffix in _REWARD_SUFFIX.items():
        for random_init, infix in ((False, ""), (True, "RandomInit")):
            ids[f"torchrl_tce/BoxPushing{infix}{suffix}-v0"] = {
                "reward_type": reward_type,
                "random_init": random_init,
            }
    return ids


BOX_PUSHING_ENV_IDS = tuple(_env_ids())


def register_box_pushing_envs() -> None:
    """Register the box pushing ids with gymnasium (idempotent)."""
    for env_id, kwargs in _env_ids().items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="torchrl_tce.envs.box_pushing.env:BoxPushingEnv",
            kwargs=kwargs,
            max_episode_steps=100,
        )


register_box_pushing_envs()
