"""Step-based box pushing environment: a torque-controlled Franka Panda pushes a box to a target.

The dynamics are those of the paper's task (docs/design.md §9): timestep 0.002 s, 10 substeps
per env step (``dt = 0.02``), 100 steps per episode. The step action ``a`` (7-D, in ``[-1, 1]``)
becomes the joint torque ``clip(10 * clip(a, -1, 1) + qfrc_bias, -90/12, 90/12)``, held for the
10 substeps; the bias (gravity and Coriolis) is the one MuJoCo computed at the start of the
previous substep, as in the original, and the motors' force range (87 / 12 N m) clips again.
The observation (28-D, float64) is
``[qpos(7), qvel(7), box_pos(3), box_quat(4), target_pos(3), target_quat(4)]``; like the rewards,
it reads the box and rod poses from the kinematics of the last substep's start.

Each ``reset`` samples the target pose (x in [0.3, 0.6], y in [-0.45, 0.45], uniform yaw, at
least 0.3 m from the box in the plane) and places the box: fixed at (0.4, 0.3) with yaw pi and
the arm at the original's fixed pose, or, with ``random_init=True``, sampled like the target with
the arm placed by the inverse kinematics that puts the tool point 0.15 m above the box centre,
pointing down. The draws follow the original's order, so a seed gives the original's episode.

Example:
    >>> import numpy as np
    >>> from torchrl_tce.envs.box_pushing import BoxPushingEnv
    >>> env = BoxPushingEnv(reward_type="dense")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape
    (28,)
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(7))
    >>> bool(terminated), bool(truncated), info["is_success"]
    (False, False, False)
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from torchrl_tce.envs.box_pushing.ik import solve_tcp_ik
from torchrl_tce.envs.box_pushing.model import (
    BOX_INIT_POS,
    BOX_INIT_QUAT,
    FIXED_INIT_QPOS,
    TORQUE_LIMITS,
    build_box_pushing_model,
)
from torchrl_tce.envs.box_pushing.rewards import (
    REWARD_TYPES,
    UNSTABLE_REWARD,
    BoxPushingState,
    RewardTerms,
    reward_from_terms,
)
from torchrl_tce.envs.mujoco_task import MujocoTaskEnv

__all__ = ["BoxPushingEnv", "yaw_quat"]

NUM_DOF = 7
OBS_DIM = 28
ARM_POS_SLICE = slice(0, 7)
BOX_POSE_SLICE = slice(14, 21)  # box pos + quat in the observation
TARGET_SLICE = slice(21, 28)  # target pos + quat
PD_GAINS_P = 0.01 * np.array([120.0, 120.0, 120.0, 120.0, 50.0, 30.0, 10.0])
PD_GAINS_D = 0.01 * np.array([10.0, 10.0, 10.0, 10.0, 6.0, 5.0, 3.0])
ACTION_SCALE = 10.0
POSE_LOW = np.array([0.3, -0.45, -0.01])  # box and target positions are drawn in this box
POSE_HIGH = np.array([0.6, 0.45, -0.01])
MIN_BOX_TARGET_DIST = 0.3
TCP_START_HEIGHT = 0.15
TCP_DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


def yaw_quat(theta: float) -> np.ndarray:
    """The task's quaternion for a drawn angle ``theta``: ``(sin(theta/2), 0, 0, cos(theta/2))``.

    This is a rotation by ``pi - theta`` about z (the convention of the original task; a uniform
    ``theta`` gives a uniform yaw either way).
    """
    return np.array([np.sin(theta / 2), 0.0, 0.0, np.cos(theta / 2)])


class BoxPushingEnv(MujocoTaskEnv):
    """Franka box pushing with a rod end-effector (see the module docstring for the dynamics).

    Args:
        reward_type: ``"dense"``, ``"temporal_sparse"`` or ``"temporal_spatial_sparse"``
            (formulas in :mod:`torchrl_tce.envs.box_pushing.rewards`).
        random_init: sample the initial box pose too (otherwise (0.4, 0.3, -0.01), yaw pi); the
            context then also holds the initial arm joints and the box pose.
        render_mode: ``None``, ``"rgb_array"``, ``"depth_array"`` or ``"human"``.
        width: render width in pixels.
        height: render height in pixels.
        camera_name: camera to render from (default: the model's ``"overview"`` camera).

    Episodes last 100 steps: ``truncated`` becomes True at step 100, where
    ``info["is_success"]`` is evaluated (False before). An unstable simulation (MuJoCo
    bad-acceleration/position/velocity warnings or a non-finite state) or a non-finite action
    ends the episode with ``terminated=True`` and reward -50, flagged by ``info["unstable"]`` /
    ``info["invalid_action"]``. The box's final distance to the goal (``box_goal_pos_dist`` in
    metres, ``box_goal_rot_dist`` in radians) is the task's ``episode_metrics``: the trainers
    log it next to the success rate.

    Example:
        >>> env = BoxPushingEnv(random_init=True)
        >>> obs, _ = env.reset(seed=1)
        >>> a = env.tracking_action(env.current_pos, np.zeros(7))
        >>> bool(np.allclose(a, 0.0))
        True
    """

    metadata = {**MujocoTaskEnv.metadata, "render_fps": 50}

    def __init__(
        self,
        reward_type: str = "dense",
        random_init: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = "overview",
    ) -> None:
        if reward_type not in REWARD_TYPES:
            raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")
        self._check_render_mode(render_mode)
        self.reward_type = reward_type
        self.random_init = bool(random_init)
        self.model = build_box_pushing_model(width, height)
        self.data = mujoco.MjData(self.model)
        self.frame_skip = 10
        self.max_episode_steps = 100
        self.num_dof = NUM_DOF
        self.failure_penalty = UNSTABLE_REWARD
        # how far the box ends from the goal: the success thresholds apply to these
        self.episode_metrics = ("box_goal_pos_dist", "box_goal_rot_dist")
        self._tip_site = self.model.site("rod_tip").id
        self._box_body = self.model.body("box").id
        self._rod_body = self.model.body("push_rod").id
        box_joint = self.model.joint("box_joint")
        self._box_qpos = slice(int(box_joint.qposadr[0]), int(box_joint.qposadr[0]) + 7)
        self._box_qvel = slice(int(box_joint.dofadr[0]), int(box_joint.dofadr[0]) + 6)
        self._target_mocap = self.model.body("target").mocapid[0]
        self.torque_limits = TORQUE_LIMITS.copy()  # N m, the controller's clip
        self._steps = 0

        self.action_space = spaces.Box(-1.0, 1.0, shape=(NUM_DOF,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        mask = np.zeros(OBS_DIM, dtype=bool)
        mask[TARGET_SLICE] = True
        if self.random_init:
            mask[ARM_POS_SLICE] = True
            mask[BOX_POSE_SLICE] = True
        self.context_mask = mask

        self._open_renderer(width, height, camera_name)
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ properties
    @property
    def elapsed_steps(self) -> int:
        """Number of steps taken since the last reset."""
        return self._steps

    @property
    def current_pos(self) -> np.ndarray:
        """Copy of the 7 arm joint positions."""
        return self.data.qpos[:NUM_DOF].copy()

    @property
    def current_vel(self) -> np.ndarray:
        """Copy of the 7 arm joint velocities."""
        return self.data.qvel[:NUM_DOF].copy()

    @property
    def rod_tip_pos(self) -> np.ndarray:
        """Copy of the rod tip position (world frame)."""
        return self.data.site_xpos[self._tip_site].copy()

    @property
    def rod_quat(self) -> np.ndarray:
        """Copy of the rod's orientation (w, x, y, z); ``(0, 1, 0, 0)`` points it down."""
        return self.data.xquat[self._rod_body].copy()

    # ------------------------------------------------------------------ control
    def tracking_action(self, des_pos: np.ndarray, des_vel: np.ndarray) -> np.ndarray:
        """PD law ``Kp (q_des - q) + Kd (qd_des - qd)`` in action units (before clip and x10).

        Args:
            des_pos: desired joint positions [7].
            des_vel: desired joint velocities [7].
        """
        des_pos, des_vel = self._desired_state(des_pos, des_vel, NUM_DOF)
        q = self.data.qpos[:NUM_DOF]
        qd = self.data.qvel[:NUM_DOF]
        return PD_GAINS_P * (des_pos - q) + PD_GAINS_D * (des_vel - qd)

    # ------------------------------------------------------------------ state access
    def set_task_state(
        self,
        qpos: np.ndarray | None = None,
        qvel: np.ndarray | None = None,
        box_pos: np.ndarray | None = None,
        box_quat: np.ndarray | None = None,
        target_pos: np.ndarray | None = None,
        target_quat: np.ndarray | None = None,
    ) -> None:
        """Overwrite parts of the state (arm joints, box pose, target pose) and recompute.

        The box velocity is zeroed whenever its pose is set.
        """
        d = self.data
        if qpos is not None:
            d.qpos[:NUM_DOF] = self._checked(qpos, NUM_DOF, "qpos")
        if qvel is not None:
            d.qvel[:NUM_DOF] = self._checked(qvel, NUM_DOF, "qvel")
        box = self._box_qpos.start
        if box_pos is not None:
            d.qpos[box : box + 3] = self._checked(box_pos, 3, "box_pos")
            d.qvel[self._box_qvel] = 0.0
        if box_quat is not None:
            quat = self._checked(box_quat, 4, "box_quat")
            d.qpos[box + 3 : box + 7] = quat / np.linalg.norm(quat)
            d.qvel[self._box_qvel] = 0.0
        if target_pos is not None:
            d.mocap_pos[self._target_mocap] = self._checked(target_pos, 3, "target_pos")
        if target_quat is not None:
            quat = self._checked(target_quat, 4, "target_quat")
            d.mocap_quat[self._target_mocap] = quat / np.linalg.norm(quat)
        mujoco.mj_forward(self.model, d)

    @staticmethod
    def _checked(value: np.ndarray, size: int, name: str) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (size,):
            raise ValueError(f"{name} must have shape ({size},), got {arr.shape}")
        return arr

    def _task_state(self, torque: np.ndarray) -> BoxPushingState:
        """The reward inputs as views of ``data``: valid until the next simulation step."""
        d = self.data
        return BoxPushingState(
            qpos=d.qpos[:NUM_DOF],
            qvel=d.qvel[:NUM_DOF],
            box_pos=d.xpos[self._box_body],
            box_quat=d.xquat[self._box_body],
            target_pos=d.mocap_pos[self._target_mocap],
            target_quat=d.mocap_quat[self._target_mocap],
            rod_tip_pos=d.site_xpos[self._tip_site],
            rod_quat=d.xquat[self._rod_body],
            torque=torque,
        )

    def _get_obs(self) -> np.ndarray:
        d = self.data
        obs = np.concatenate(
            [
                d.qpos[:NUM_DOF],
                d.qvel[:NUM_DOF],
                d.xpos[self._box_body],
                d.xquat[self._box_body],
                d.mocap_pos[self._target_mocap],
                d.mocap_quat[self._target_mocap],
            ]
        )
        if not np.isfinite(obs).all():
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        return obs

    # ------------------------------------------------------------------ gym API
    def _sample_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos = self.np_random.uniform(low=POSE_LOW, high=POSE_HIGH)
        return pos, yaw_quat(self.np_random.uniform(0.0, 2.0 * np.pi))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        if self.random_init:
            box_pos, box_quat = self._sample_pose()
        else:
            box_pos, box_quat = BOX_INIT_POS.copy(), BOX_INIT_QUAT.copy()
        target_pos, target_quat = self._sample_pose()
        while np.linalg.norm(target_pos[:2] - box_pos[:2]) < MIN_BOX_TARGET_DIST:
            target_pos, target_quat = self._sample_pose()
        d = self.data
        d.qpos[self._box_qpos] = np.concatenate([box_pos, box_quat])
        d.mocap_pos[self._target_mocap] = target_pos
        d.mocap_quat[self._target_mocap] = target_quat
        if self.random_init:
            tcp_goal = box_pos + np.array([0.0, 0.0, TCP_START_HEIGHT])
            d.qpos[:NUM_DOF] = solve_tcp_ik(self.model, d, tcp_goal, TCP_DOWN_QUAT).qpos
        else:
            d.qpos[:NUM_DOF] = FIXED_INIT_QPOS
        mujoco.mj_forward(self.model, d)
        self._steps = 0
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), self._info()

    def _info(
        self,
        terms: RewardTerms | None = None,
        is_success: bool = False,
        unstable: bool = False,
        invalid: bool = False,
    ) -> dict[str, Any]:
        if terms is None:
            terms = RewardTerms.from_state(self._task_state(np.zeros(NUM_DOF)))
        # after a failure MuJoCo may have reset the state: its distances would measure nothing
        failed = unstable or invalid
        return {
            "box_goal_pos_dist": math.nan if failed else terms.box_goal_pos_dist,
            "box_goal_rot_dist": math.nan if failed else terms.box_goal_rot_dist,
            "rod_tip_box_dist": terms.rod_tip_box_dist,
            "rod_tilt": terms.rod_tilt,
            "is_success": bool(is_success),
            "unstable": bool(unstable),
            "invalid_action": bool(invalid),
        }

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (NUM_DOF,):
            raise ValueError(f"action must have shape ({NUM_DOF},), got {action.shape}")
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        if not np.isfinite(action).all():
            info = self._info(invalid=True)
            return self._get_obs(), UNSTABLE_REWARD, True, truncated, info

        # np.minimum / np.maximum rather than np.clip: same values, less dispatch per step
        torque = ACTION_SCALE * np.minimum(np.maximum(action, -1.0), 1.0)
        model, d = self.model, self.data
        # The bias compensation is held for the whole step: MuJoCo computed it at the start of
        # the previous substep (or in reset's mj_forward).
        limits = self.torque_limits
        np.minimum(np.maximum(torque + d.qfrc_bias[:NUM_DOF], -limits), limits, out=d.ctrl)
        warnings_before = self._warning_count()
        mujoco.mj_step(model, d, nstep=self.frame_skip)
        unstable = self._warning_count() > warnings_before or not (
            np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        )
        if unstable:
            info = self._info(unstable=True)
            return self._get_obs(), UNSTABLE_REWARD, True, truncated, info

        terms = RewardTerms.from_state(self._task_state(torque))
        reward = reward_from_terms(terms, self.reward_type, last_step=truncated)
        success = truncated and terms.success()
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, False, truncated, self._info(terms, is_success=success)

