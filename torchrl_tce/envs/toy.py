"""A tiny trackable task (a point mass), cheap enough for unit tests and tutorials."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class PointMassTask(gym.Env):
    """A unit point mass in ``num_dof`` dimensions pushed by a bounded force towards a goal.

    Dynamics (semi-implicit Euler, one integration step per control step):
    ``vel += dt * force``, ``pos += dt * vel`` with ``force = force_scale * clip(a, -1, 1)``.
    The goal is drawn uniformly from ``[-0.5, 0.5]^D`` at reset; the mass starts at rest at
    the origin. Reward per step: ``-||pos - goal|| - 1e-3 * ||force||^2``. The episode
    terminates when the mass leaves the box ``|pos_i| <= bound``; success means
    ``||pos - goal|| < 0.05``. The context is the goal (``context_mask``).

    It follows the trackable-task protocol (:mod:`torchrl_tce.envs.protocol`): the
    controller is PD, ``force = kp * (des_pos - pos) + kd * (des_vel - vel)``.

    Args:
        num_dof: dimension of the space.
        max_episode_steps: episode length ``T``.
        dt: control step in seconds.
        bound: half width of the allowed box; leaving it terminates the episode.
        kp, kd: PD gains of ``tracking_action``.
        force_scale: force of a unit action.

    Example:
        >>> task = PointMassTask()
        >>> obs, info = task.reset(seed=0)
        >>> obs.shape
        (6,)
        >>> obs, reward, terminated, truncated, info = task.step(task.action_space.sample())
    """

    metadata = {"render_modes": []}

    failure_penalty: float = -10.0

    def __init__(
        self,
        num_dof: int = 2,
        max_episode_steps: int = 50,
        dt: float = 0.02,
        bound: float = 1.0,
        kp: float = 400.0,
        kd: float = 40.0,
        force_scale: float = 100.0,
    ) -> None:
        if num_dof < 1:
            raise ValueError(f"num_dof must be >= 1, got {num_dof}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}")
        self.num_dof = int(num_dof)
        self.max_episode_steps = int(max_episode_steps)
        self.dt = float(dt)
        self.bound = float(bound)
        self.kp, self.kd, self.force_scale = float(kp), float(kd), float(force_scale)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.num_dof,), np.float32)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (3 * self.num_dof,), np.float64)
        self.context_mask = np.zeros(3 * self.num_dof, dtype=bool)
        self.context_mask[2 * self.num_dof :] = True
        self._pos = np.zeros(self.num_dof)
        self._vel = np.zeros(self.num_dof)
        self._goal = np.zeros(self.num_dof)
        self._steps = 0

    @property
    def current_pos(self) -> np.ndarray:
        return self._pos.copy()

    @property
    def current_vel(self) -> np.ndarray:
        return self._vel.copy()

    def tracking_action(self, des_pos: np.ndarray, des_vel: np.ndarray) -> np.ndarray:
        """PD law in action units (before clipping)."""
        force = self.kp * (des_pos - self._pos) + self.kd * (des_vel - self._vel)
        return force / self.force_scale

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._pos, self._vel, self._goal])

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._pos = np.zeros(self.num_dof)
        self._vel = np.zeros(self.num_dof)
        self._goal = self.np_random.uniform(-0.5, 0.5, self.num_dof)
        self._steps = 0
        return self._obs(), {"is_success": False, "unstable": False, "invalid_action": False}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.num_dof,):
            raise ValueError(f"action must have shape ({self.num_dof},), got {action.shape}")
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        info = {"is_success": False, "unstable": False, "invalid_action": False}
        if not np.all(np.isfinite(action)):
            info["invalid_action"] = True
            return self._obs(), self.failure_penalty, True, truncated, info
        force = self.force_scale * np.clip(action, -1.0, 1.0)
        self._vel = self._vel + self.dt * force
        self._pos = self._pos + self.dt * self._vel
        distance = float(np.linalg.norm(self._pos - self._goal))
        reward = -distance - 1e-3 * float(force @ force)
        info["is_success"] = distance < 0.05
        terminated = bool(np.any(np.abs(self._pos) > self.bound))
        return self._obs(), reward, terminated, truncated, info
