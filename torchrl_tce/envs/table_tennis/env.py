"""Step-based table tennis 4D: return a served ball so that it lands on a goal on the far side.

The task of the paper (the original's ``TableTennis4D`` and ``TableTennisRndInit``): the scene of
:mod:`torchrl_tce.envs.table_tennis.model`, 4 substeps of 2 ms per step (``dt = 0.008``), at
most 350 steps. The step action (7-D) is the motor control in [-1, 1]; the observation (19-D) is
``[q(7), qd(7), ball joint positions x, y, z (3), goal x, y (2)]`` (the ball's z joint measures
from 0.1 m above the floor).

Each reset draws the ball's start ``x ~ U(-1, -0.2)``, ``y ~ U(-0.65, 0.65)`` at joint height
1.75 with velocity (2.5, 0, 0.5) m/s, redrawn until a ballistic check says it crosses the net and
lands on the robot's half, then the landing goal ``x ~ U(-1, -0.2)``, ``y ~ U(-0.65, 0.65)`` on
the opponent's half; the arm starts at ``[0, 0, 0, 1.5, 0, 0, 1.5]`` at rest or, with
``random_init=True``, perturbed by ``U(-1, 1) * 0.1 *`` the joint range widths
``[5.2, 4, 5.6, 4, 6.1, 3.2, 4.4]`` and clipped to the limits (fancy_gym's random-robot variant).
The context is the ball's start x, y and the goal.

Game phases, checked after every substep: until the paddle (``bat`` or ``bat_back``) touches the
ball, a ball on the floor ends the episode; after the hit, the first floor or table contact is the
landing and ends it (on the table at ``x < 0``: returned). The episode also ends at step 350 (as
``terminated``, like the original). The reward is 0 except at the end:

* no hit: ``0.2 (1 - tanh(d_rb^2))``, ``d_rb`` the smallest ball-paddle distance seen;
* hit, no landing: ``2 (1 - tanh(d_rb^2)) + (1 - tanh(d_bg^2))``, ``d_bg`` the smallest planar
  ball-goal distance seen;
* landed: ``2 (1 - tanh(d_rb^2)) + 4 (1 - tanh(d_land^2)) + [landing x < 0]``.

``max_episode_steps`` < 350 truncates earlier, without a reward (the paper's runs: 300 steps).
``is_success``: returned and landing within 0.2 m of the goal. Info of every step: ``hit_ball``,
``ball_returned_success``, ``land_dist_error`` (10 before a landing), ``is_success``,
``num_steps``, ``unstable``, ``invalid_action``. A step whose simulation goes unstable (MuJoCo's
bad-acceleration/position/velocity warning, after which MuJoCo resets the state itself, or a
non-finite state) or whose action is not finite ends the episode with reward -25 and flags it.

Example:
    >>> import numpy as np
    >>> env = TableTennisEnv()
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, int(env.context_mask.sum())
    ((19,), 4)
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(7))
    >>> bool(terminated), info["hit_ball"]
    (False, False)
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import spaces

from torchrl_tce.envs.mujoco_task import MujocoTaskEnv
from torchrl_tce.envs.table_tennis.model import (
    INIT_ARM_QPOS,
    JOINT_POS_HIGH,
    JOINT_POS_LOW,
    TABLE_HEIGHT,
    build_table_tennis_model,
)

__all__ = ["TableTennisEnv", "serve_is_valid"]

NUM_DOF = 7
OBS_DIM = 19
CONTEXT_LOW = np.array([-1.0, -0.65])
CONTEXT_HIGH = np.array([-0.2, 0.65])
BALL_START_HEIGHT = 1.75  # of the ball's z joint
BALL_START_VEL = np.array([2.5, 0.0, 0.5])
PD_GAINS_P = 0.5 * np.array([1.0, 4.0, 2.0, 4.0, 1.0, 4.0, 1.0])
PD_GAINS_D = 0.5 * np.array([0.1, 0.4, 0.2, 0.4, 0.1, 0.4, 0.1])
RANDOM_INIT_SCALE = 0.1
JOINT_RANGE_WIDTHS = np.array([5.2, 4.0, 5.6, 4.0, 6.1, 3.2, 4.4])
SUCCESS_DISTANCE = 0.2
GAME_STEPS = 350  # the game ends (with its reward) after this many steps
NO_LANDING_ERROR = 10.0
UNSTABLE_REWARD = -25.0
# an MP that learns its duration / delay (the original's own MP settings; the paper's runs fix
# them): the bounds, and the penalty per unit outside them of the black-box execution
TIMING_BOUNDS = {"tau": (0.8, 1.5), "delay": (0.05, 0.15)}
TIMING_PENALTY = 3.0
_NET_HEIGHT = 0.1
_TABLE_X_MAX = 1.1
_TABLE_Y_RANGE = (-0.6, 0.6)
_GRAVITY = 9.81


def serve_is_valid(state: np.ndarray) -> bool:
    """The original's ballistic check of a serve ``[x, y, z_joint, vx, vy, vz]``: it starts on the
    opponent's side moving towards the robot, clears the net and lands on the table."""
    x, y, z_joint, vx, vy, vz = (float(v) for v in state)
    z = z_joint - TABLE_HEIGHT + 0.1  # height above the table of the ball's centre
    if x > -0.2 or vx < 0.0:
        return False
    g = _GRAVITY
    t_net = (2.0 * vz / g + np.sqrt(4 * vz**2 / g**2 - 8 * (_NET_HEIGHT - z) / g)) / 2.0
    if x + vx * t_net < 0.05:
        return False
    t_land = (2.0 * vz / g + np.sqrt(4 * vz**2 / g**2 + 8 * z / g)) / 2.0
    if x + vx * t_land > _TABLE_X_MAX:
        return False
    return bool(_TABLE_Y_RANGE[0] <= y + vy * t_land <= _TABLE_Y_RANGE[1])


class TableTennisEnv(MujocoTaskEnv):
    """Table tennis 4D (see the module docstring for dynamics, reset, phases and rewards).

    Args:
        random_init: perturb the arm's initial joints (the paper's ``RndInit`` variant).
        render_mode: ``None``, ``"rgb_array"``, ``"depth_array"`` or ``"human"``.
        width: render width in pixels.
        height: render height in pixels.
        camera_name: camera to render from (default: the model's ``"side"`` camera).
        max_episode_steps: at most 350 (the game's own end, with its reward). Fewer cut the
            episode there as a truncation without reward, as a shorter movement primitive
            does in the original (the paper's runs: 300).

    Example:
        >>> env = TableTennisEnv(random_init=True)
        >>> obs, _ = env.reset(seed=1)
        >>> bool(np.all(obs[:7] >= JOINT_POS_LOW) and np.all(obs[:7] <= JOINT_POS_HIGH))
        True
    """

    metadata = {**MujocoTaskEnv.metadata, "render_fps": 125}

    def __init__(
        self,
        random_init: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
        camera_name: str | None = "side",
        max_episode_steps: int = GAME_STEPS,
    ) -> None:
        if not (isinstance(max_episode_steps, int) and 1 <= max_episode_steps <= GAME_STEPS):
            raise ValueError(f"max_episode_steps must be an integer in [1, {GAME_STEPS}], got {max_episode_steps!r}")
        self._check_render_mode(render_mode)
        self.random_init = bool(random_init)
        self.model = build_table_tennis_model(width, height)
        self.data = mujoco.MjData(self.model)
        self.frame_skip = 4
        self.max_episode_steps = max_episode_steps
        self.num_dof = NUM_DOF
        self.failure_penalty = UNSTABLE_REWARD
        self.reward_event = "hit_ball"
        self.episode_metrics = ("hit_ball", "land_dist_error")
        self.desired_pos_bounds = (JOINT_POS_LOW.copy(), JOINT_POS_HIGH.copy())
        self.timing_bounds = dict(TIMING_BOUNDS)
        self.timing_penalty = TIMING_PENALTY
        geom = self.model.geom
        self._ball_geom = geom("ball").id
        self._paddle_geoms = {geom("bat").id, geom("bat_back").id}
        self._bat = geom("bat").id
        self._floor = geom("floor").id
        self._table = geom("table_tennis_table").id
        self._ball_body = self.model.body("ball").id
        self._goal_site = self.model.site("goal").id
        self._ball_qpos = slice(7, 10)
        self.goal = np.zeros(2)
        self._reset_game()

        self.action_space = spaces.Box(-1.0, 1.0, shape=(NUM_DOF,), dtype=np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(OBS_DIM,), dtype=np.float64)
        mask = np.zeros(OBS_DIM, dtype=bool)
        mask[[14, 15, 17, 18]] = True
        self.context_mask = mask

        self._open_renderer(width, height, camera_name)
        mujoco.mj_forward(self.model, self.data)

    def _reset_game(self) -> None:
        self._steps = 0
        self.hit_ball = False
        self.landed = False
        self.returned = False
        self.landing_pos: np.ndarray | None = None
        self._terminated = False
        self._min_ball_paddle = np.inf
        self._min_ball_goal = np.inf

    # ------------------------------------------------------------------ properties
    @property
    def current_pos(self) -> np.ndarray:
        """Copy of the 7 arm joint positions."""
        return self.data.qpos[:NUM_DOF].copy()

    @property
    def current_vel(self) -> np.ndarray:
        """Copy of the 7 arm joint velocities."""
        return self.data.qvel[:NUM_DOF].copy()

    @property
    def ball_pos(self) -> np.ndarray:
        """Copy of the ball's world position."""
        return self.data.xpos[self._ball_body].copy()

    # ------------------------------------------------------------------ control
    def tracking_action(self, des_pos: np.ndarray, des_vel: np.ndarray) -> np.ndarray:
        """PD law ``Kp (q_des - q) + Kd (qd_des - qd)`` (no gravity compensation), clipped to
        the action range [-1, 1]."""
        des_pos, des_vel = self._desired_state(des_pos, des_vel, NUM_DOF)
        action = PD_GAINS_P * (des_pos - self.data.qpos[:NUM_DOF]) + PD_GAINS_D * (
            des_vel - self.data.qvel[:NUM_DOF]
        )
        return np.clip(action, -1.0, 1.0)

    # ------------------------------------------------------------------ gym API
    def _draw_serve(self) -> np.ndarray:
        while True:
            x = self.np_random.uniform(CONTEXT_LOW[0], CONTEXT_HIGH[0])
            y = self.np_random.uniform(CONTEXT_LOW[1], CONTEXT_HIGH[1])
            state = np.array([x, y, BALL_START_HEIGHT, *BALL_START_VEL])
            if serve_is_valid(state):
                return state

    def _get_obs(self) -> np.ndarray:
        d = self.data
        obs = np.concatenate([d.qpos[:NUM_DOF], d.qvel[:NUM_DOF], d.qpos[self._ball_qpos], self.goal])
        if not np.isfinite(obs).all():
            obs = np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)
        return obs

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        serve = self._draw_serve()
        self.goal = self.np_random.uniform(CONTEXT_LOW, CONTEXT_HIGH)
        d = self.data
        d.qpos[self._ball_qpos] = serve[:3]
        d.qvel[self._ball_qpos] = serve[3:]
        self.model.site_pos[self._goal_site] = [*self.goal, TABLE_HEIGHT]
        qpos = INIT_ARM_QPOS.copy()
        if self.random_init:
            qpos += self.np_random.uniform(-1.0, 1.0, NUM_DOF) * JOINT_RANGE_WIDTHS * RANDOM_INIT_SCALE
            qpos = np.clip(qpos, JOINT_POS_LOW, JOINT_POS_HIGH)
        d.qpos[:NUM_DOF] = qpos
        d.qvel[:NUM_DOF] = 0.0
        mujoco.mj_forward(self.model, d)
        self._reset_game()
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), self._info()

    def _touching(self, geoms: set[int], other: int) -> bool:
        d = self.data
        for contact in d.contact[: d.ncon]:
            pair = (int(contact.geom1), int(contact.geom2))
            if other in pair and (pair[0] in geoms or pair[1] in geoms):
                return True
        return False

    def _update_game(self) -> None:
        """The original's phase bookkeeping after one substep."""
        ball = {self._ball_geom}
        if not self.hit_ball:
            self.hit_ball = self._touching(self._paddle_geoms, self._ball_geom)
            if not self.hit_ball and self._touching(ball, self._floor):
                self.landing_pos = self.ball_pos
                self._terminated = True
        if self.hit_ball and not self.landed:
            if self._touching(ball, self._floor):
                self.landed, self.landing_pos, self._terminated = True, self.ball_pos, True
            elif self._touching(ball, self._table):
                self.landed, self.landing_pos, self._terminated = True, self.ball_pos, True
                self.returned = bool(self.landing_pos[0] < 0.0)
        ball_pos = self.data.xpos[self._ball_body]
        self._min_ball_paddle = min(self._min_ball_paddle, float(np.linalg.norm(
            ball_pos - self.data.geom_xpos[self._bat])))
        self._min_ball_goal = min(self._min_ball_goal, float(np.linalg.norm(ball_pos[:2] - self.goal)))

    def _reward(self) -> float:
        racket = 1.0 - np.tanh(self._min_ball_paddle**2)
        if not self.hit_ball:
            return 0.2 * racket
        if self.landing_pos is None:
            return 2.0 * racket + (1.0 - np.tanh(self._min_ball_goal**2))
        landing_error = float(np.linalg.norm(self.goal - self.landing_pos[:2]))
        over_net = float(self.landing_pos[0] < 0.0)
        return 2.0 * racket + 4.0 * (1.0 - np.tanh(landing_error**2)) + over_net

    def _info(self, unstable: bool = False, invalid: bool = False) -> dict[str, Any]:
        error = (float(np.linalg.norm(self.landing_pos[:2] - self.goal))
                 if self.landing_pos is not None else NO_LANDING_ERROR)
        return {
            "hit_ball": bool(self.hit_ball),
            "ball_returned_success": bool(self.returned),
            "land_dist_error": error,
            "is_success": bool(self.returned and error < SUCCESS_DISTANCE),
            "num_steps": self._steps,
            "unstable": bool(unstable),
            "invalid_action": bool(invalid),
        }

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (NUM_DOF,):
            raise ValueError(f"action must have shape ({NUM_DOF},), got {action.shape}")
        if not np.isfinite(action).all():
            self._steps += 1
            return self._get_obs(), UNSTABLE_REWARD, True, False, self._info(invalid=True)
        d = self.data
        d.ctrl[:] = action
        warnings_before = self._warning_count()
        for _ in range(self.frame_skip):
            mujoco.mj_step(self.model, d)
            self._update_game()
        self._steps += 1
        if self._warning_count() > warnings_before or not (
            np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()
        ):
            return self._get_obs(), UNSTABLE_REWARD, True, False, self._info(unstable=True)
        terminated = self._terminated or self._steps >= GAME_STEPS
        truncated = not terminated and self._steps >= self.max_episode_steps
        reward = self._reward() if terminated else 0.0
        if self.render_mode == "human":
            self.render()
        return self._get_obs(), reward, terminated, truncated, self._info()

