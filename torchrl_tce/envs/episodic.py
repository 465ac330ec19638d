"""Trajectory-tracking execution: one whole desired trajectory per action, one episode per step.

:class:`TrajectoryTrackingEnv` wraps any trackable task (:mod:`torchrl_tce.envs.protocol`)
and runs the task's low-level controller over the full desired trajectory inside the
calling process, so one ``step()`` returns the complete episode as one transition.

Time convention (docs/design.md §4): with the boundary condition at ``t0 = init_time``,
row ``k`` of the desired trajectory is the state wanted at ``t_k = t0 + (k + 1) * dt``,
i.e. at the end of control step ``k``; the controller of step ``k`` tracks row ``k``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from torchrl_tce.envs.protocol import DEFAULT_FAILURE_PENALTY, check_trackable

STEP_INFO_KEYS = (
    "step_obs",
    "step_reward",
    "step_terminated",
    "step_truncated",
    "step_valid",
    "executed_pos",
    "executed_vel",
)
"""Per-step entries of the episode ``info`` (leading dimension ``T``, ``T + 1`` for ``step_obs``)."""

INVALID_TRAJECTORY_RULES = ("step_penalty", "episode_penalty", "none")
"""What the execution does with a desired trajectory outside a task's ``desired_pos_bounds``."""


class TrajectoryTrackingEnv(gym.Wrapper):
    """Execute a whole desired trajectory per ``step()`` with the task's own controller.

    Reset returns the context observation (``obs[task.context_mask]``, or the whole observation
    with ``full_context``) and an ``info`` with
    the boundary condition ``init_time`` (0.0), ``init_pos`` [D], ``init_vel`` [D] and the
    full reset observation ``observation``.

    The action is the desired trajectory: a mapping with ``"pos"`` and ``"vel"`` arrays of
    shape [T, D] (or a ``(pos, vel)`` pair). ``step()`` tracks it until the task terminates
    or truncates, or all ``T`` rows are used, and returns ``(context, episode_return,
    terminated, truncated, info)``; the episode is always over afterwards. ``info`` holds

    - ``step_obs`` [T + 1, obs_dim]: the observation before the first step, then after each
      step; ``step_reward``, ``step_terminated``, ``step_truncated``, ``step_valid`` [T];
      ``executed_pos``, ``executed_vel`` [T, D] (the task's ``current_pos``/``current_vel``
      after each step). Entries after the last valid step are invalid (``step_valid`` False):
      rewards and flags are zero, states repeat the last valid state.
    - ``success`` / ``is_success`` (the task's success at the last valid step), ``unstable``,
      ``invalid_action``, ``episode_length`` (number of valid steps).
    - ``metrics``: ``{name: value}`` for each of the task's ``episode_metrics``, read from the
      last valid step's info (NaN for an episode that failed before or at that step).

    Joint limits: for a task with ``desired_pos_bounds`` ``(low, high)``, ``invalid_trajectory``
    says what happens to a desired trajectory that leaves them:

    - ``"step_penalty"`` (the default; the paper's TCE runs): the rewards from the first step
      whose desired position is outside on are replaced by
      ``-(mean(max(q_des - high, 0)) + mean(max(low - q_des, 0)))`` of each step's desired
      position (0 for steps back inside); the simulation runs on.
    - ``"episode_penalty"`` (the original tasks' black-box execution, which the official BBRL
      runs used): nothing is simulated; the episode is one terminated step whose reward is that
      penalty over the whole trajectory (means over all ``T x D`` entries), with
      ``invalid_action=True`` and NaN metrics.
    - ``"none"``: the trajectory is tracked and rewarded as any other.

    Learned timing: the action may carry ``"timing_violation"`` (a float >= 0), how far the MP's
    learned duration / delay lies outside its bounds (the trajectory itself uses the clamped
    timing). Under ``"episode_penalty"`` a positive value makes the trajectory invalid too, and
    ``task.timing_penalty`` times it is added to the penalty (the original table tennis: 3);
    ``"none"`` ignores it and ``"step_penalty"`` refuses it (TCE runs fix the timing).

    Event rewards: for a task with a ``reward_event`` (a boolean step-info entry), the rewards
    from the first step where it is True on are summed onto that step and the later steps get
    0 (``collect_event_rewards=True``, the default). The episode return is unchanged; a
    step-based credit assignment (TCE's segments) then credits the whole outcome to the event,
    as the paper's runs did for hopper jump's lift-off. Without the event nothing changes.

    Failures never reach the simulator's internals: a trajectory of the wrong shape raises a
    ``ValueError``; a non-finite trajectory is not simulated and yields a one-step episode
    with reward ``failure_penalty`` and ``invalid_action=True``; a step whose reward or
    observation is not finite, or that raises ``mujoco.FatalError``, ends the episode with
    the penalty and ``unstable=True`` (tasks may also flag ``info["unstable"]`` themselves).

    Args:
        task: a trackable task (gymnasium env following :mod:`torchrl_tce.envs.protocol`).
        failure_penalty: reward of a failed episode's last step; defaults to the task's
            ``failure_penalty`` attribute, else :data:`DEFAULT_FAILURE_PENALTY`.
        collect_event_rewards: apply the event-reward remap of a task with a ``reward_event``.
        invalid_trajectory: one of :data:`INVALID_TRAJECTORY_RULES` (above).
        full_context: the context is the whole observation, not the task's ``context_mask``
            entries (the paper's TCE policies read the whole reset observation, BBRL's the
            context entries).

    Example:
        >>> import numpy as np
        >>> from torchrl_tce.envs.toy import PointMassTask
        >>> env = TrajectoryTrackingEnv(PointMassTask(num_dof=2, max_episode_steps=50))
        >>> context, info = env.reset(seed=0)
        >>> pos = np.zeros((50, 2)); vel = np.zeros((50, 2))
        >>> context, ret, terminated, truncated, info = env.step({"pos": pos, "vel": vel})
        >>> info["step_obs"].shape, bool(np.isclose(info["step_reward"].sum(), ret))
        ((51, 6), True)
    """

    def __init__(
        self, task: gym.Env, failure_penalty: float | None = None,
        collect_event_rewards: bool = True,
        invalid_trajectory: str = "step_penalty",
        full_context: bool = False,
    ) -> None:
        if invalid_trajectory not in INVALID_TRAJECTORY_RULES:
            raise ValueError(f"invalid_trajectory must be one of {INVALID_TRAJECTORY_RULES}, "
                             f"got {invalid_trajectory!r}")
        check_trackable(task)
        super().__init__(task)
        self.horizon = int(task.max_episode_steps)
        self.num_dof = int(task.num_dof)
        self.dt = float(task.dt)
        obs_shape = task.observation_space.shape
        if obs_shape is None or len(obs_shape) != 1:
            raise ValueError(f"task observation_space must be 1-D, got shape {obs_shape}")
        self.obs_dim = int(obs_shape[0])
        self.context_mask = np.asarray(task.context_mask, dtype=bool)
        if self.context_mask.shape != (self.obs_dim,):
            raise ValueError(
                f"task context_mask must have shape ({self.obs_dim},), got {self.context_mask.shape}"
            )
        if full_context:
            self.context_mask = np.ones(self.obs_dim, dtype=bool)
        if failure_penalty is None:
            failure_penalty = getattr(task, "failure_penalty", DEFAULT_FAILURE_PENALTY)
        self.failure_penalty = float(failure_penalty)
        self.metric_names = tuple(getattr(task, "episode_metrics", ()))
        self.reward_event = getattr(task, "reward_event", None) if collect_event_rewards else None
        self.invalid_trajectory = invalid_trajectory
        timing_penalty = getattr(task, "timing_penalty", None)
        self.timing_penalty = None if timing_penalty is None else float(timing_penalty)
        bounds = getattr(task, "desired_pos_bounds", None) if invalid_trajectory != "none" else None
        self.desired_pos_bounds = None if bounds is None else tuple(
            np.asarray(b, dtype=np.float64) for b in bounds)
        traj_box = gym.spaces.Box(-np.inf, np.inf, (self.horizon, self.num_dof), np.float64)
        self.action_space = gym.spaces.Dict({"pos": traj_box, "vel": traj_box})
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, (int(self.context_mask.sum()),), np.float64
        )
        self._reset_obs: np.ndarray | None = None
        self._init_pos = np.zeros(self.num_dof)
        self._init_vel = np.zeros(self.num_dof)

    @property
    def task(self) -> gym.Env:
        """The wrapped trackable task."""
        return self.env

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, task_info = self.env.reset(seed=seed, options=options)
        obs = np.asarray(obs, dtype=np.float64)
        self._reset_obs = obs
        info = dict(task_info)
        info["observation"] = obs.copy()
        info["init_time"] = 0.0
        self._init_pos = np.asarray(self.env.current_pos, dtype=np.float64)
        self._init_vel = np.asarray(self.env.current_vel, dtype=np.float64)
        info["init_pos"] = self._init_pos.copy()
        info["init_vel"] = self._init_vel.copy()
        return obs[self.context_mask], info

    def _parse_action(self, action: Any) -> tuple[np.ndarray, np.ndarray, float]:
        timing_violation = 0.0
        if isinstance(action, Mapping):
            missing = [key for key in ("pos", "vel") if key not in action]
            if missing:
                raise ValueError(f"trajectory action lacks key(s) {missing}; needs 'pos' and 'vel'")
            pos, vel = action["pos"], action["vel"]
            if "timing_violation" in action:
                timing_violation = self._check_timing_violation(action["timing_violation"])
        elif isinstance(action, (tuple, list)) and len(action) == 2:
            pos, vel = action
        else:
            raise TypeError(
                "action must be a mapping with 'pos' and 'vel' arrays or a (pos, vel) pair, "
                f"got {type(action).__name__}"
            )
        expected = (self.horizon, self.num_dof)
        parsed = []
        for name, value in (("pos", pos), ("vel", vel)):
            array = np.asarray(value, dtype=np.float64)
            if array.shape != expected:
                raise ValueError(
                    f"desired trajectory {name!r} must have shape {expected} (T, D), "
                    f"got {array.shape}"
                )
            parsed.append(array)
        return parsed[0], parsed[1], timing_violation

    def _check_timing_violation(self, value: Any) -> float:
        value = float(np.asarray(value, dtype=np.float64).reshape(()))
        if not value >= 0:
            raise ValueError(f"timing_violation must be a finite value >= 0, got {value}")
        if value > 0 and self.invalid_trajectory == "step_penalty":
            raise ValueError(
                "a learned duration / delay outside its bounds has no per-step penalty: use "
                "invalid_trajectory='episode_penalty' (the original black-box rule) or 'none'"
            )
        if value > 0 and self.invalid_trajectory == "episode_penalty" and self.timing_penalty is None:
            raise ValueError("the task defines no timing_penalty for a learned timing outside its bounds")
        return value

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._reset_obs is None:
            raise RuntimeError(
                "TrajectoryTrackingEnv.step() needs a reset() first (one episode per step)"
            )
        pos, vel, timing_violation = self._parse_action(action)
        reset_obs, self._reset_obs = self._reset_obs, None
        T, D = self.horizon, self.num_dof
        out = {
            "step_obs": np.empty((T + 1, self.obs_dim)),
            "step_reward": np.zeros(T),
            "step_terminated": np.zeros(T, dtype=bool),
            "step_truncated": np.zeros(T, dtype=bool),
            "step_valid": np.zeros(T, dtype=bool),
            "executed_pos": np.empty((T, D)),
            "executed_vel": np.empty((T, D)),
        }
        out["step_obs"][0] = reset_obs
        finite = bool(np.isfinite(pos).all() and np.isfinite(vel).all())
        outside = self._limit_violation(pos) if finite and self.desired_pos_bounds is not None else None
        if self.invalid_trajectory == "episode_penalty" and finite and (
                timing_violation > 0 or (outside is not None and outside.any())):
            penalty = (self.timing_penalty or 0.0) * timing_violation
            penalty += 0.0 if outside is None else float(outside.mean())
            length, unstable, last_info = self._reject(out, -penalty)
            invalid = True
        elif finite:
            length, unstable, last_info, event_step = self._track(pos, vel, out)
            invalid = bool(last_info.get("invalid_action", False))
            if self.invalid_trajectory == "step_penalty" and outside is not None:
                self._penalize_from_first_violation(outside, out["step_reward"], length)
            # an event at the first step is not one (the official remap's rule)
            if event_step is not None and 0 < event_step < length:
                rewards = out["step_reward"]
                rewards[event_step] = rewards[event_step:length].sum()
                rewards[event_step + 1 :] = 0.0
        else:
            length, unstable, last_info = self._reject(out, self.failure_penalty)
            invalid = True
        out["step_valid"][:length] = True
        # invalid tail: repeat the last valid state so that downstream code sees finite values
        out["step_obs"][length + 1 :] = out["step_obs"][length]
        out["executed_pos"][length:] = out["executed_pos"][length - 1]
        out["executed_vel"][length:] = out["executed_vel"][length - 1]
        terminated = bool(out["step_terminated"][:length].any())
        success = bool(last_info.get("is_success", last_info.get("success", False)))
        info = dict(out)
        info.update(
            success=success,
            is_success=success,
            unstable=unstable,
            invalid_action=invalid,
            episode_length=length,
            metrics={name: float(last_info.get(name, np.nan)) for name in self.metric_names},
        )
        context = out["step_obs"][length][self.context_mask]
        episode_return = float(out["step_reward"].sum())
        return context, episode_return, terminated, not terminated, info

    def _limit_violation(self, pos: np.ndarray) -> np.ndarray:
        """Per step, ``mean(max(q_des - high, 0)) + mean(max(low - q_des, 0))`` over the DoF [T]."""
        low, high = self.desired_pos_bounds
        return np.maximum(pos - high, 0.0).mean(-1) + np.maximum(low - pos, 0.0).mean(-1)

    @staticmethod
    def _penalize_from_first_violation(violation: np.ndarray, rewards: np.ndarray, length: int) -> None:
        outside = np.flatnonzero(violation[:length] > 0)
        if outside.size:
            rewards[outside[0] : length] = -violation[outside[0] : length]

    def _reject(self, out: dict[str, np.ndarray], reward: float) -> tuple[int, bool, dict[str, Any]]:
        """A trajectory that is not simulated: a one-step episode with ``reward``."""
        out["step_obs"][1] = out["step_obs"][0]
        out["step_reward"][0] = reward
        out["step_terminated"][0] = True
        out["executed_pos"][0] = self._init_pos
        out["executed_vel"][0] = self._init_vel
        return 1, False, {"is_success": False}

    def _track(
        self, pos: np.ndarray, vel: np.ndarray, out: dict[str, np.ndarray]
    ) -> tuple[int, bool, dict[str, Any], int | None]:
        task = self.env
        step_obs, rewards = out["step_obs"], out["step_reward"]
        terminated_flags, truncated_flags = out["step_terminated"], out["step_truncated"]
        executed_pos, executed_vel = out["executed_pos"], out["executed_vel"]
        tracking_action, task_step = task.tracking_action, task.step
        info: dict[str, Any] = {}
        length, crashed = self.horizon, False
        event, event_step = self.reward_event, None
        # The loop only records: finiteness is checked once, vectorised, afterwards. A state
        # that turned non-finite is cut there; simulating on from it cannot change the
        # recorded prefix, and MuJoCo tasks flag (and end on) instability themselves.
        for k in range(self.horizon):
            try:
                obs, reward, terminated, truncated, info = task_step(
                    tracking_action(pos[k], vel[k])
                )
            except mujoco.FatalError:
                length, crashed = k + 1, True
                break
            step_obs[k + 1] = obs
            rewards[k] = reward
            executed_pos[k] = task.current_pos
            executed_vel[k] = task.current_vel
            if event_step is None and event is not None and info.get(event, False):
                event_step = k
            if terminated or truncated:
                terminated_flags[k] = terminated
                truncated_flags[k] = truncated
                length = k + 1
                break
        unstable = crashed or bool(info.get("unstable", False))
        finite = np.isfinite(rewards[:length]) & np.isfinite(step_obs[1 : length + 1]).all(axis=1)
        finite &= np.isfinite(executed_pos[:length]).all(axis=1)
        finite &= np.isfinite(executed_vel[:length]).all(axis=1)
        if crashed:
            finite[length - 1] = False
        if unstable or not finite.all():
            last = length - 1 if finite.all() else int(np.argmin(finite))
            unstable, length = True, last + 1
            # a step the task flagged itself carries the task's penalty; else ours
            if not finite[last]:
                rewards[last] = self.failure_penalty
            step_obs[length] = step_obs[last]
            executed_pos[last] = executed_pos[last - 1] if last else self._init_pos
            executed_vel[last] = executed_vel[last - 1] if last else self._init_vel
            rewards[length:] = 0.0
            terminated_flags[:] = False
            truncated_flags[:] = False
            terminated_flags[last] = True
            info = {"is_success": False}
        return length, unstable, info, event_step
