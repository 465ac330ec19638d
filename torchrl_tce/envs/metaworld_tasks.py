"""Meta-World v3 tasks as trackable tasks (goal observable, seeded goal sampling, 500 steps)."""

from __future__ import annotations

import types
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

METAWORLD_TASK_NAMES: tuple[str, ...]
"""The 50 Meta-World v3 task names (e.g. ``"reach-v3"``)."""


def _task_names() -> tuple[str, ...]:
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    return tuple(ALL_V3_ENVIRONMENTS)


METAWORLD_TASK_NAMES = _task_names()

_UNSTABLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
)


def _touching_object(env: Any, object_geom_id: int) -> bool:
    """Meta-World's ``touching_object`` (both finger pads push on the object) with the
    contacts selected by array masks instead of one Python object per contact: the same forces
    summed in the same order, so the same answer (Meta-World's loop took about a quarter of a
    push-v3 step)."""
    contact = env.data.contact
    geom1, geom2 = contact.geom1, contact.geom2
    on_object = (geom1 == object_geom_id) | (geom2 == object_geom_id)
    force, address = env.data.efc_force, contact.efc_address
    left, right = (sum(force[address[on_object & ((geom1 == pad) | (geom2 == pad))]].tolist())
                   for pad in env._finger_pad_geoms)
    return 0 < left and 0 < right


class MetaWorldTask(gym.Wrapper):
    """One Meta-World v3 task with a random, seeded goal per reset and the MP interface.

    The goal-observable version of the task is used (39-D observation, the goal in the last
    three entries), with a fresh object/goal configuration drawn at every reset from the
    env's own generator, so ``reset(seed=s)`` is reproducible and later unseeded resets
    continue that stream. Step actions are 4-D (xyz hand displacement, gripper) and are
    clipped to ``[-1, 1]``.

    Trackable-task protocol (:mod:`torchrl_tce.envs.protocol`), 4 DoF:

    - ``current_pos`` = [mocap xyz (the commanded hand position), finger joint position
      (``r_close``, 0 open to 0.04 closed)]; ``current_vel`` = zeros (the MP starts at rest).
      The gripper DoF thus starts near the neutral command 0 rather than at the open command
      -1: with -1 the small MP perturbations never close the gripper, and tasks whose reward
      is gated by a closed gripper (e.g. button-press-topdown) get no signal at all.
    - ``tracking_action(des_pos, des_vel)`` = [clip((xyz_des - mocap xyz) * 100, -1, 1),
      clip(gripper_des, -1, 1)]: the position-delta controller moves the hand target by
      ``action * 0.01`` m per step, so a desired step below 1 cm is reached exactly. It acts
      on the commanded position, not on the measured hand: closing the loop on the measured
      hand turns the step into an integrator that oscillates around the target (centimetre
      errors), while the weld makes the hand follow the commanded position within millimetres.
    - ``context_mask``: all True (the context is the whole reset observation).

    Step info adds ``is_success`` (bool of Meta-World's ``success``), ``unstable`` and
    ``invalid_action``. A non-finite action is not simulated: the step returns the last
    observation, ``failure_penalty`` and ``terminated=True``. A MuJoCo instability warning
    (bad qacc/qpos/qvel, after which MuJoCo silently resets the state) or a non-finite state
    ends the episode the same way with ``unstable=True``. Episodes truncate after 500 steps.

    Args:
        task_name: a Meta-World v3 name, e.g. ``"reach-v3"`` (see :data:`METAWORLD_TASK_NAMES`).
        seed: optional seed of the goal generator (same as the first ``reset(seed=...)``).
        render_mode: passed to Meta-World.
        failure_penalty: reward of an invalid or unstable step (Meta-World step rewards
            lie in [0, 10]; the default -10 is below any regular step).

    Example:
        >>> task = MetaWorldTask("reach-v3", seed=0)
        >>> obs, info = task.reset(seed=0)
        >>> obs.shape, task.num_dof, task.max_episode_steps
        ((39,), 4, 500)
        >>> action = task.tracking_action(task.current_pos, task.current_vel)
        >>> obs, reward, terminated, truncated, info = task.step(action)
    """

    def __init__(
        self,
        task_name: str,
        seed: int | None = None,
        render_mode: str | None = None,
        failure_penalty: float = -10.0,
    ) -> None:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE

        if task_name not in METAWORLD_TASK_NAMES:
            import difflib

            close = difflib.get_close_matches(task_name, METAWORLD_TASK_NAMES, n=5)
            raise ValueError(
                f"unknown Meta-World v3 task_name {task_name!r}; close matches: {close}"
            )
        env_cls = ALL_V3_ENVIRONMENTS_GOAL_OBSERVABLE[f"{task_name}-goal-observable"]
        env = env_cls(seed=seed, render_mode=render_mode)
        # new goal per reset, drawn from env.np_random (seedable) instead of np.random
        env._freeze_rand_vec = False
        env.seeded_rand_vec = True
        super().__init__(env)
        self.task_name = task_name
        self.failure_penalty = float(failure_penalty)
        self.dt = float(env.dt)
        self.max_episode_steps = int(env.max_path_length)
        self.num_dof = 4
        self.action_scale = float(env.action_scale)
        self._inv_action_scale = 1.0 / self.action_scale
        self.context_mask = np.ones(env.observation_space.shape[0], dtype=bool)
        finger = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_JOINT, "r_close")
        self._finger_qpos_adr = int(env.model.jnt_qposadr[finger])
        pads = [mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, name)
                for name in ("leftpad_geom", "rightpad_geom")]
        if min(pads) >= 0:
            env._finger_pad_geoms = tuple(pads)
            env.touching_object = types.MethodType(_touching_object, env)
        self._last_obs = np.zeros(env.observation_space.shape[0])
        self._done = True
        self._warning_count = 0

    @property
    def _data(self) -> mujoco.MjData:
        return self.env.data

    @property
    def current_pos(self) -> np.ndarray:
        data = self._data
        pos = np.empty(4)
        pos[:3] = data.mocap_pos[0]
        pos[3] = data.qpos[self._finger_qpos_adr]
        return pos

    @property
    def current_vel(self) -> np.ndarray:
        return np.zeros(4)

    def tracking_action(self, des_pos: np.ndarray, des_vel: np.ndarray) -> np.ndarray:
        """Position-delta controller: the hand target moves to ``des_pos[:3]`` if within 1 cm."""
        action = np.empty(4)
        np.subtract(des_pos[:3], self._data.mocap_pos[0], out=action[:3])
        action[:3] *= self._inv_action_scale
        action[3] = des_pos[3]
        # ufuncs instead of np.clip: this runs once per control step
        return np.maximum(np.minimum(action, 1.0, out=action), -1.0, out=action)

    def _warnings(self) -> int:
        warning = self._data.warning
        return sum(int(warning[index].number) for index in _UNSTABLE_WARNINGS)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        raw = self.env.unwrapped
        if seed is not None:
            raw.seed(int(seed))
        obs, _ = self.env.reset()
        self._last_obs = np.asarray(obs, dtype=np.float64)
        self._warning_count = self._warnings()
        self._done = False
        return self._last_obs.copy(), {
            "is_success": False,
            "unstable": False,
            "invalid_action": False,
        }

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (4,):
            raise ValueError(f"Meta-World action must have shape (4,), got {action.shape}")
        if self._done:
            raise RuntimeError("MetaWorldTask.step() called on a finished episode: call reset()")
        if not np.isfinite(action).all():
            self._done = True
            info = {"is_success": False, "unstable": False, "invalid_action": True}
            return self._last_obs.copy(), self.failure_penalty, True, False, info
        obs, reward, terminated, truncated, info = self.env.step(np.clip(action, -1.0, 1.0))
        data = self._data
        unstable = (
            self._warnings() != self._warning_count
            or not np.isfinite(obs).all()
            or not np.isfinite(data.qpos).all()
            or not np.isfinite(data.qvel).all()
            or not np.isfinite(reward)
        )
        info = dict(info, is_success=bool(info["success"]) and not unstable, unstable=unstable)
        info["invalid_action"] = False
        if unstable:
            obs, reward, terminated = self._last_obs.copy(), self.failure_penalty, True
        else:
            self._last_obs = np.asarray(obs, dtype=np.float64)
        self._done = bool(terminated or truncated)
        return obs, float(reward), bool(terminated), bool(truncated), info
