"""Hopper jump task (gymnasium's Hopper jumping onto a goal) as a step-based gymnasium env.

Importing this package registers the gymnasium ids (250 steps each)::

    torchrl_tce/HopperJump-v0        (dense reward)
    torchrl_tce/HopperJumpSparse-v0  (reward at the last step: the paper's variant)

Example:
    >>> import gymnasium as gym
    >>> import torchrl_tce.envs.hopper_jump  # noqa: F401  (registers the ids)
    >>> env = gym.make("torchrl_tce/HopperJumpSparse-v0")
    >>> env.unwrapped.max_episode_steps
    250
"""

from __future__ import annotations

import gymnasium as gym

from torchrl_tce.envs.hopper_jump.env import HopperJumpEnv

__all__ = ["HOPPER_JUMP_ENV_IDS", "HopperJumpEnv", "register_hopper_jump_envs"]

HOPPER_JUMP_ENV_IDS = ("torchrl_tce/HopperJump-v0", "torchrl_tce/HopperJumpSparse-v0")


def register_hopper_jump_envs() -> None:
    """Register the hopper jump ids with gymnasium (idempotent)."""
    for env_id, sparse in zip(HOPPER_JUMP_ENV_IDS, (False, True)):
        if env_id not in gym.registry:
            gym.register(
                id=env_id,
                entry_point="torchrl_tce.envs.hopper_jump.env:HopperJumpEnv",
                kwargs={"sparse": sparse},
                max_episode_steps=250,
            )


register_hopper_jump_envs()
