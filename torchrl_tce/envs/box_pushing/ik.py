"""Damped-least-squares inverse kinematics for the rod end-effector.

The task is 6 rows: the rod tip position (3) and the rod axis direction (3 rows of rank 2; the
rotation about the rod is left free). A null-space term pulls the arm towards a comfortable
posture, and every iterate is clipped to the joint limits.

Example:
    >>> import mujoco, numpy as np
    >>> from torchrl_tce.envs.box_pushing.model import build_box_pushing_model
    >>> from torchrl_tce.envs.box_pushing.ik import solve_rod_ik
    >>> model = build_box_pushing_model()
    >>> data = mujoco.MjData(model)
    >>> res = solve_rod_ik(model, data, np.array([0.4, 0.3, 0.14]), np.array([0.0, 0.0, -1.0]))
    >>> bool(res.position_error < 1e-4)
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from torchrl_tce.envs.box_pushing.model import JOINT_POS_MAX, JOINT_POS_MIN

__all__ = ["COMFORT_POSTURE", "IKResult", "solve_rod_ik"]

COMFORT_POSTURE = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])


@dataclass
class IKResult:
    """Solution of :func:`solve_rod_ik`."""

    qpos: np.ndarray  # [7] joint positions
    position_error: float  # ||tip - target|| (m)
    axis_error: float  # angle between the rod axis and the desired axis (rad)
    iterations: int


def solve_rod_ik(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    tip_target: np.ndarray,
    axis_target: np.ndarray,
    q_init: np.ndarray | None = None,
    q_comfort: np.ndarray = COMFORT_POSTURE,
    site_name: str = "rod_tip",
    damping: float = 1e-2,
    null_gain: float = 0.3,
    max_step: float = 0.2,
    max_iterations: int = 200,
    tolerance: float = 1e-5,
) -> IKResult:
    """Find arm joints placing the rod tip at ``tip_target`` with its axis along ``axis_target``.

    Only the first 7 position coordinates of ``data`` (the arm) are changed; the function runs
    forward kinematics on ``data`` and leaves it at the solution.

    Args:
        model: the box pushing model.
        data: scratch or live data of ``model``.
        tip_target: desired tip position [3] (m, world frame).
        axis_target: desired rod axis [3] (normalised internally); ``[0, 0, -1]`` points down.
        q_init: start of the iteration (default ``q_comfort``).
        q_comfort: posture the null-space term pulls towards.
        site_name: the tip site.
        damping: the damping lambda of ``J^T (J J^T + lambda^2 I)^-1``.
        null_gain: gain of the null-space pull per iteration.
        max_step: largest joint change per iteration (rad, infinity norm).
        max_iterations: iteration cap.
        tolerance: stop when the task error and the null-space step both fall below this.
    """
    tip_target = np.asarray(tip_target, dtype=np.float64)
    axis_target = np.asarray(axis_target, dtype=np.float64)
    if tip_target.shape != (3,) or axis_target.shape != (3,):
        raise ValueError(
            f"tip_target and axis_target must have shape (3,), got {tip_target.shape} and "
            f"{axis_target.shape}"
        )
    axis_target = axis_target / np.linalg.norm(axis_target)
    site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site_name)
    if site_id < 0:
        raise ValueError(f"site_name {site_name!r} is not a site of the model")
    q = np.array(COMFORT_POSTURE if q_init is None else q_init, dtype=np.float64)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    eye7 = np.eye(7)
    iterations = 0
    for iterations in range(1, max_iterations + 1):  # noqa: B007 (reported after the loop)
        data.qpos[:7] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        tip = data.site_xpos[site_id]
        axis = data.site_xmat[site_id].reshape(3, 3)[:, 2]
        error = np.concatenate([tip_target - tip, axis_target - axis])
        mujoco.mj_jacSite(model, data, jacp, jacr, site_id)
        # d(axis)/dt = omega x axis = -[axis]_x omega
        skew = np.array(
            [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]
        )
        jac = np.vstack([jacp[:, :7], -skew @ jacr[:, :7]])
        gram = jac @ jac.T + damping**2 * np.eye(6)
        pinv = jac.T @ np.linalg.solve(gram, np.eye(6))
        # Exact projector (the damped one would leave a residual pull on the task).
        null_space = eye7 - np.linalg.pinv(jac, rcond=1e-4) @ jac
        null_step = null_gain * null_space @ (q_comfort - q)
        if np.linalg.norm(error) < tolerance and np.linalg.norm(null_step) < tolerance:
            break
        dq = pinv @ error + null_step
        dq *= min(1.0, max_step / max(np.abs(dq).max(), 1e-12))
        q = np.clip(q + dq, JOINT_POS_MIN, JOINT_POS_MAX)
    data.qpos[:7] = q
    mujoco.mj_kinematics(model, data)
    tip = data.site_xpos[site_id]
    axis = data.site_xmat[site_id].reshape(3, 3)[:, 2]
    return IKResult(
        qpos=q.copy(),
        position_error=float(np.linalg.norm(tip - tip_target)),
        axis_error=float(np.arccos(np.clip(axis @ axis_target, -1.0, 1.0))),
        iterations=iterations,
    )
