"""Step-based hopper jump: the Hopper jumps as high as it can and lands on a goal on the floor.

The task of the paper (the original's ``HopperJump`` / ``HopperJumpSparse``): the model of
:mod:`torchrl_tce.envs.hopper_jump.model`, 4 substeps of 2 ms per step (``dt = 0.008``), 250
steps per episode, never terminated early. The step action (3-D) is the motor control, clipped
to [-1, 1] by MuJoCo; the observation (16-D) is
``[qpos(6), clip(qvel, -10, 10)(6), foot_site - goal(3), goal_x(1)]``.

Each reset draws the goal ``x ~ U(0.3, 1.35)`` (on the floor, y = z = 0), then the start pose:
the torso 1.5 m high (it drops onto the floor first) and the joints perturbed by
``U([-0.5, -0.2, 0], [0, 0, 0.785])`` (thigh, leg, foot), zero velocities; the draws follow the
original's order, so a seed gives the original's episode. The context is the three initial
joint angles and the goal x.

Rewards (``action cost = 1e-3 |a|^2`` every step; ``goal_dist`` = distance from the foot site to
the goal; ``contact_dist`` = ``goal_dist`` at the first floor contact after the foot left the
floor, 5 until then):

* ``sparse=True`` (the paper's variant): ``-cost`` before the last step; at step 250
  ``2 healthy + 10 max_height - 3 goal_dist - 2 contact_dist - cost``, where ``max_height`` is
  the highest torso height seen and ``healthy`` is 1 while the torso is above 0.5 m and all
  joint states lie in (-100, 100);
* ``sparse=False``: every step ``healthy + 3 height - 3 goal_dist - cost``.

Info of every step: ``height``, ``max_height``, ``goal_dist``, ``contact_dist`` (0 before the
landing, as the original logs it), ``healthy``, ``has_left_floor``, ``is_success`` (always False:
the task defines none; its measures are ``max_height`` and ``goal_dist``), ``unstable``,
``invalid_action``.

Example:
    >>> import numpy as np
    >>> env = HopperJumpEnv(sparse=True)
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, env.context_mask.sum()
    ((16,), np.int64(4))
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(3))
    >>> bool(terminated), bool(truncated), round(info["max_height"], 3)
    (False, False, 1.5)
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from torchrl_tce.envs.hopper_jump.model import build_hopper_jump_model
from torchrl_tce.envs.mujoco_task import MujocoTaskEnv

__all__ = ["HopperJumpEnv"]

NUM_DOF = 3
OBS_DIM = 16
JOINTS = slice(3, 6)  # thigh, leg, foot in qpos / qvel
INIT_TORSO_HEIGHT = 1.5
RESET_NOISE_LOW = np.array([0.0, 0.0, 0.0, -0.5, -0.2, 0.0])
RESET_NOISE_HIGH = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.785])
GOAL_X_RANGE = (0.3, 1.35)
PD_GAIN_P = 1.0
PD_GAIN_D = 0.1
CTRL_COST_WEIGHT = 1e-3
HEALTHY_Z_MIN = 0.5
HEALTHY_STATE_RANGE = (-100.0, 100.0)
NO_CONTACT_DIST = 5.0  # contact distance used by the reward before the landing
UNSTABLE_REWARD = -50.0
# (healthy reward, height weight, goal distance weight, contact distance weight)
REWARD_WEIGHTS = {True: (2.0, 10.0, 3.0, 2.0), False: (1.0, 3.0, 3.0, 0.0)}


class HopperJumpEnv(MujocoTaskEnv):
    """Hopper jump (see the module docstring for dynamics, reset, rewards and info).

    Args:
        sparse: the sparse reward at the last step (the paper's variant) or the dense one.
        render_mode: ``None``, ``"rgb_array"``, ``"depth_array"`` or ``"human"``.
        width: render width in pixels.
        height: render height in pixels.
        camera_name: camera to render from (default: the model's torso-tracking camera).

    Example:
        >>> env = HopperJumpEnv()
        >>> _ = env.reset(seed=1)
        >>> bool(np.allclose(env.tracking_action(env.current_pos, np.zeros(3)), 0.0))
        True
    """

    metadata = {**MujocoTaskEnv.metadata, "render_fps": 125}

    def __init__(
        self,
        sparse: bool = True,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = "track",
    ) -> None:
        self._check_render_mode(render_mode)
        self.sparse = bool(sparse)
        self.model = build_hopper_jump_model(width, height)
        self.data = mujoco.MjData(self.model)
        self.frame_skip = 4
        self.max_episode_steps = 250
        self.num_dof = NUM_DOF
        self.failure_penalty = UNSTABLE_REWARD
        self.reward_event = "has_left_floor"
        self.episode_metrics = ("max_height", "goal_dist")
        self._torso = self.model.body("torso").id
        self._foot_site = self.model.site("foot_site").id
        self._goal_site = self.model.site("goal_site").id
        self._floor = self.model.geom("floor").id
        self._foot_geom = self.model.geom("foot_geom").id
        self.init_qpos = self.model.qpos0.copy()
        self.init_qpos[1] = INIT_TORSO_HEIGHT
        self.goal = np.zeros(3)
        self._reset_counters()

        self.action_space = spaces.Box(-1.0, 1.0, shape=(NUM_DOF,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        mask = np.zeros(OBS_DIM, dtype=bool)
        mask[JOINTS] = True
        mask[-1] = True
        self.context_mask = mask

        self._open_renderer(width, height, camera_name)
        mujoco.mj_forward(self.model, self.data)

    def _reset_counters(self) -> None:
        self._steps = 0
        self.max_height = 0.0
        self.init_floor_contact = False
        self.has_left_floor = False
        self.contact_with_floor = False
        self.contact_dist: float | None = None

    # ------------------------------------------------------------------ properties
    @property
    def current_pos(self) -> np.ndarray:
        """Copy of the three joint angles (thigh, leg, foot)."""
        return self.data.qpos[JOINTS].copy()

    @property
    def current_vel(self) -> np.ndarray:
        """Copy of the three joint velocities."""
        return self.data.qvel[JOINTS].copy()

    @property
    def torso_height(self) -> float:
        """Height of the torso's frame origin (the original's measure of the jump)."""
        return float(self.data.xpos[self._torso, 2])

    @property
    def foot_pos(self) -> np.ndarray:
        """Copy of the foot site's position."""
        return self.data.site_xpos[self._foot_site].copy()

    @property
    def is_healthy(self) -> bool:
        """Torso above 0.5 m and every joint state but the root's x and z within (-100, 100)."""
        low, high = HEALTHY_STATE_RANGE
        state = np.concatenate([self.data.qpos, self.data.qvel])[2:]
        return bool(np.all((low < state) & (state < high)) and HEALTHY_Z_MIN < self.data.qpos[1])

    # ------------------------------------------------------------------ control
    def tracking_action(self, des_pos: np.ndarray, des_vel: np.ndarray) -> np.ndarray:
        """PD law ``(q_des - q) + 0.1 (qd_des - qd)``, clipped to the action range [-1, 1]."""
        des_pos, des_vel = self._desired_state(des_pos, des_vel, NUM_DOF)
        action = PD_GAIN_P * (des_pos - self.data.qpos[JOINTS]) + PD_GAIN_D * (
            des_vel - self.data.qvel[JOINTS]
        )
        return np.clip(action, -1.0, 1.0)

    # ------------------------------------------------------------------ gym API
    def _foot_touches_floor(self) -> bool:
        d = self.data
        pair = {self._floor, self._foot_geom}
        return any({int(c.geom1), int(c.geom2)} == pair for c in d.contact[: d.ncon])

    def _get_obs(self) -> np.ndarray:
        d = self.data
        obs = np.concatenate([
            d.qpos, np.clip(d.qvel, -10.0, 10.0), d.site_xpos[self._foot_site] - self.goal,
            self.goal[:1],
        ])
        if not np.isfinite(obs).all():
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        return obs

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self.goal = np.array([self.np_random.uniform(*GOAL_X_RANGE, 1)[0], 0.0, 0.0])
        self.model.site_pos[self._goal_site] = self.goal
        qpos = self.init_qpos + self.np_random.uniform(
            RESET_NOISE_LOW, RESET_NOISE_HIGH, size=self.model.nq
        )
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self._reset_counters()
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), self._info(self.torso_height, self._goal_dist())

    def _goal_dist(self) -> float:
        return float(np.linalg.norm(self.data.site_xpos[self._foot_site] - self.goal))

    def _info(
        self, height: float, goal_dist: float, unstable: bool = False, invalid: bool = False
    ) -> dict[str, Any]:
        return {
            "height": height,
            "max_height": float(self.max_height),
            "goal_dist": goal_dist,
            "contact_dist": float(self.contact_dist or 0.0),
            "healthy": self.is_healthy,
            "has_left_floor": bool(self.has_left_floor),
            "is_success": False,
            "unstable": bool(unstable),
            "invalid_action": bool(invalid),
        }

    def _update_contact_state(self) -> None:
        # the original's bookkeeping: first contact, then leaving the floor, then landing
        touching = False if self.contact_with_floor else self._foot_touches_floor()
        if not self.init_floor_contact:
            self.init_floor_contact = touching
        if self.init_floor_contact and not self.has_left_floor:
            self.has_left_floor = not touching
        if not self.contact_with_floor and self.has_left_floor:
            self.contact_with_floor = touching

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (NUM_DOF,):
            raise ValueError(f"action must have shape ({NUM_DOF},), got {action.shape}")
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        if not np.isfinite(action).all():
            info = self._info(self.torso_height, self._goal_dist(), invalid=True)
            return self._get_obs(), UNSTABLE_REWARD, True, truncated, info

        d = self.data
        d.ctrl[:] = action
        warnings_before = self._warning_count()
        mujoco.mj_step(self.model, d, nstep=self.frame_skip)
        if self._warning_count() > warnings_before or not (
            np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        ):
            info = self._info(self.torso_height, self._goal_dist(), unstable=True)
            return self._get_obs(), UNSTABLE_REWARD, True, truncated, info

        height = self.torso_height
        self.max_height = max(height, self.max_height)
        self._update_contact_state()
        goal_dist = self._goal_dist()
        if self.contact_dist is None and self.contact_with_floor:
            self.contact_dist = goal_dist
        reward = -CTRL_COST_WEIGHT * float(np.sum(np.square(action)))
        if not self.sparse or truncated:
            healthy_w, height_w, dist_w, contact_w = REWARD_WEIGHTS[self.sparse]
            jump_height = self.max_height if self.sparse else height
            contact_dist = self.contact_dist or NO_CONTACT_DIST
            reward += (healthy_w * self.is_healthy + height_w * jump_height - dist_w * goal_dist
                       - contact_w * contact_dist)
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, False, truncated, self._info(height, goal_dist)

