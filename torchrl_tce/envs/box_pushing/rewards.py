"""Reward terms and success predicate of the box pushing task (pure numpy, no simulator).

Every reward is a function of a :class:`BoxPushingState` snapshot, so it can be checked against
an independent computation. Conventions: quaternions are ``(w, x, y, z)``; ``torque`` is the
commanded torque *without* bias compensation, i.e. ``10 * clip(action, -1, 1)``.

Reward types (``dist = ||box - target||``, ``rot = rotation_distance(box, target)``,
``tip = clip(||box - rod_tip||, 0.05, 100)``, ``limits`` = joint limit penalty,
``tilt`` = rod tilt penalty, ``tilt/pi`` once the rod's rotation from pointing down exceeds
pi/4):

* ``"dense"`` (every step): ``limits - 2 tip - 3.5 dist - rot/pi - 5e-4 |torque|^2 - tilt``.
* ``"temporal_sparse"``: every step ``limits - 2 tip - 0.02 |torque|^2 - tilt``; at the last step
  additionally ``-350 dist - 100 rot/pi - 50 |qvel|``.
* ``"temporal_spatial_sparse"``: the same per-step terms; at the last step, only when
  ``dist < 0.1``, the bonus ``300 + clip(-1050 dist, -100, 0) + clip(-150 rot/pi, -100, 0)``
  (a positive reward only for ending near the target, shaped inside that radius).

Example:
    >>> import numpy as np
    >>> from torchrl_tce.envs.box_pushing.rewards import rotation_distance
    >>> q = np.array([1.0, 0.0, 0.0, 0.0])
    >>> r = np.array([np.cos(0.25), 0.0, 0.0, np.sin(0.25)])  # 0.5 rad about z
    >>> round(float(rotation_distance(q, r)), 6)
    0.5
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchrl_tce.envs.box_pushing.model import JOINT_POS_MAX, JOINT_POS_MIN, JOINT_VEL_MAX

__all__ = [
    "REWARD_TYPES",
    "SUCCESS_POS_THRESHOLD",
    "SUCCESS_ROT_THRESHOLD",
    "UNSTABLE_REWARD",
    "BoxPushingState",
    "RewardTerms",
    "box_pushing_reward",
    "is_success",
    "joint_limit_penalty",
    "reward_from_terms",
    "rod_tilt",
    "rotation_distance",
]

REWARD_TYPES = ("dense", "temporal_sparse", "temporal_spatial_sparse")
SUCCESS_POS_THRESHOLD = 0.05
SUCCESS_ROT_THRESHOLD = 0.5
UNSTABLE_REWARD = -50.0
SPATIAL_BONUS_RADIUS = 0.1


@dataclass
class BoxPushingState:
    """Snapshot of the quantities the rewards depend on (all numpy float64)."""

    qpos: np.ndarray  # [7] arm joint positions
    qvel: np.ndarray  # [7] arm joint velocities
    box_pos: np.ndarray  # [3]
    box_quat: np.ndarray  # [4] (w, x, y, z)
    target_pos: np.ndarray  # [3]
    target_quat: np.ndarray  # [4]
    rod_tip_pos: np.ndarray  # [3]
    rod_quat: np.ndarray  # [4] (w, x, y, z) of the rod body; (0, 1, 0, 0) points it down
    torque: np.ndarray  # [7] 10 * clip(action, -1, 1)


def _norm3(vec: np.ndarray) -> float:
    return math.sqrt(float(vec @ vec))


def rotation_distance(quat_a: np.ndarray, quat_b: np.ndarray) -> float:
    """Angle (rad, in [0, pi]) of the rotation between two unit quaternions: 2 arccos|<a, b>|."""
    dot = abs(float(quat_a @ quat_b))
    return 2.0 * math.acos(min(dot, 1.0))


def joint_limit_penalty(qpos: np.ndarray, qvel: np.ndarray) -> float:
    """Minus the total violation of the joint position and velocity limits (0 inside them)."""
    pos_violation = np.maximum(qpos - JOINT_POS_MAX, 0.0) + np.maximum(JOINT_POS_MIN - qpos, 0.0)
    vel_violation = np.maximum(np.abs(qvel) - JOINT_VEL_MAX, 0.0)
    return -float(pos_violation.sum() + vel_violation.sum())


ROD_DOWN_QUAT = np.array([0.0, 1.0, 0.0, 0.0])


def rod_tilt(rod_quat: np.ndarray) -> float:
    """Rotation distance (rad) of the rod's orientation from pointing straight down.

    As in the original task this is the full rotation angle to ``(0, 1, 0, 0)``, so a rotation
    about the rod's own axis counts too.
    """
    return rotation_distance(rod_quat, ROD_DOWN_QUAT)


def is_success(
    box_pos: np.ndarray, box_quat: np.ndarray, target_pos: np.ndarray, target_quat: np.ndarray
) -> bool:
    """Success predicate: position error < 0.05 m and rotation distance < 0.5 rad."""
    pos_ok = _norm3(box_pos - target_pos) < SUCCESS_POS_THRESHOLD
    return pos_ok and rotation_distance(box_quat, target_quat) < SUCCESS_ROT_THRESHOLD


@dataclass
class RewardTerms:
    """The scalar quantities the rewards combine (computed once per step)."""

    box_goal_pos_dist: float
    box_goal_rot_dist: float
    rod_tip_box_dist: float
    rod_tilt: float
    joint_limit_penalty: float
    torque_sq_sum: float
    qvel_norm: float

    @classmethod
    def from_state(cls, state: BoxPushingState) -> RewardTerms:
        """Evaluate the terms of ``state``."""
        return cls(
            box_goal_pos_dist=_norm3(state.box_pos - state.target_pos),
            box_goal_rot_dist=rotation_distance(state.box_quat, state.target_quat),
            rod_tip_box_dist=_norm3(state.box_pos - state.rod_tip_pos),
            rod_tilt=rod_tilt(state.rod_quat),
            joint_limit_penalty=joint_limit_penalty(state.qpos, state.qvel),
            torque_sq_sum=float(state.torque @ state.torque),
            qvel_norm=math.sqrt(float(state.qvel @ state.qvel)),
        )

    def success(self) -> bool:
        """The success predicate on these terms."""
        return (
            self.box_goal_pos_dist < SUCCESS_POS_THRESHOLD
            and self.box_goal_rot_dist < SUCCESS_ROT_THRESHOLD
        )


def _step_terms(terms: RewardTerms, energy_weight: float) -> float:
    tip_dist = min(max(terms.rod_tip_box_dist, 0.05), 100.0)
    tilt_penalty = terms.rod_tilt / math.pi if terms.rod_tilt > math.pi / 4 else 0.0
    return (
        terms.joint_limit_penalty
        - 2.0 * tip_dist
        - energy_weight * terms.torque_sq_sum
        - tilt_penalty
    )


def reward_from_terms(terms: RewardTerms, reward_type: str, last_step: bool) -> float:
    """Reward of one step from precomputed :class:`RewardTerms` (see the module docstring)."""
    dist = terms.box_goal_pos_dist
    rot = terms.box_goal_rot_dist
    if reward_type == "dense":
        return _step_terms(terms, 5e-4) - 3.5 * dist - rot / math.pi
    if reward_type == "temporal_sparse":
        reward = _step_terms(terms, 0.02)
        if last_step:
            reward += -350.0 * dist - 100.0 * rot / math.pi - 50.0 * terms.qvel_norm
        return reward
    if reward_type == "temporal_spatial_sparse":
        reward = _step_terms(terms, 0.02)
        if last_step and dist < SPATIAL_BONUS_RADIUS:
            reward += 300.0 + max(-1050.0 * dist, -100.0) + max(-150.0 * rot / math.pi, -100.0)
        return reward
    raise ValueError(f"reward_type must be one of {REWARD_TYPES}, got {reward_type!r}")


def box_pushing_reward(state: BoxPushingState, reward_type: str, last_step: bool) -> float:
    """Reward of one step (see the module docstring for the formulas).

    Args:
        state: the post-step snapshot (with the torque commanded in that step).
        reward_type: one of ``"dense"``, ``"temporal_sparse"``, ``"temporal_spatial_sparse"``.
        last_step: whether this step ends the episode by time (adds the end terms).
    """
    return reward_from_terms(RewardTerms.from_state(state), reward_type, last_step)
