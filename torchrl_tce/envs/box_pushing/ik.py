"""Inverse kinematics that places the arm above the box at reset, as the original task does.

The procedure is the original's (so that a random box pose gets the same arm pose): a weighted,
regularised least-squares velocity for the tool point ``tcp`` (position and the Siciliano
quaternion error, both clipped), plus a null-space velocity towards a home posture that also
pushes away from the joint limits, integrated with an adaptive step (shrunk by 0.7 when the error
grows, grown by 1.025 otherwise) from the start posture until the squared error falls below
1e-5 or 1000 steps pass. Every iterate is clipped to the task's joint limits.

Example:
    >>> import mujoco, numpy as np
    >>> from torchrl_tce.envs.box_pushing.model import build_box_pushing_model
    >>> from torchrl_tce.envs.box_pushing.ik import solve_tcp_ik
    >>> model = build_box_pushing_model()
    >>> data = mujoco.MjData(model)
    >>> res = solve_tcp_ik(model, data, np.array([0.4, 0.3, 0.14]), np.array([0.0, 1.0, 0.0, 0.0]))
    >>> bool(res.squared_error < 1e-5)
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from torchrl_tce.envs.box_pushing.model import JOINT_POS_MAX, JOINT_POS_MIN

__all__ = ["IKResult", "START_POSTURE", "quaternion_error", "solve_tcp_ik"]

START_POSTURE = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
HOME_POSTURE = np.array(
    [3.57795216e-09, 1.74532920e-01, 3.30500960e-08, -8.72664630e-01, -1.14096181e-07,
     1.22173047e00, 7.85398126e-01]
)
TASK_GAINS = np.array([33.9403713446798, 30.9403713446798, 33.9403713446798,
                       27.69370238555632, 33.98706171459314, 30.9185531893281])
NULL_GAINS = 5.0 * np.array([7.675519770796831, 2.676935478437176, 8.539040163444975,
                             1.270446361314313, 8.87752182480855, 2.186782233762969,
                             4.414432577659688])
LIMIT_GAIN = 20.0
LIMIT_MARGIN = 0.1
REGULARISATION = 1e-6


@dataclass
class IKResult:
    """Solution of :func:`solve_tcp_ik`."""

    qpos: np.ndarray  # [7] joint positions
    squared_error: float  # |pos error|^2 + |quat - quat_target|^2 at the solution
    iterations: int


def quaternion_error(current: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """Orientation error (3) between unit quaternions ``(w, x, y, z)`` (Siciliano eq. 3.91)."""
    w_c, x_c, y_c, z_c = current
    w_d, x_d, y_d, z_d = desired
    # v_d x v_c written out: np.cross costs more than the rest of an IK iteration
    cross = np.array([y_d * z_c - z_d * y_c, z_d * x_c - x_d * z_c, x_d * y_c - y_d * x_c])
    return w_c * desired[1:] - w_d * current[1:] - cross


def solve_tcp_ik(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    pos_target: np.ndarray,
    quat_target: np.ndarray,
    q_start: np.ndarray = START_POSTURE,
    body_name: str = "tcp",
    tolerance: float = 1e-5,
    max_iterations: int = 1000,
) -> IKResult:
    """Joint positions putting body ``body_name`` at ``pos_target`` with ``quat_target``.

    Only the arm coordinates ``qpos[:7]`` of ``data`` change; ``data`` is left at the solution
    after :func:`mujoco.mj_forward`.

    Args:
        model: the box pushing model.
        data: scratch or live data of ``model``.
        pos_target: world position [3] of the tool point.
        quat_target: world orientation [4] ``(w, x, y, z)``; ``(0, 1, 0, 0)`` points it down.
        q_start: the first iterate.
        body_name: the tool body.
        tolerance: stop once the squared error falls below it.
        max_iterations: step cap.
    """
    pos_target = np.asarray(pos_target, dtype=np.float64)
    quat_target = np.asarray(quat_target, dtype=np.float64)
    if pos_target.shape != (3,) or quat_target.shape != (4,):
        raise ValueError(
            f"pos_target and quat_target must have shapes (3,) and (4,), got {pos_target.shape} "
            f"and {quat_target.shape}"
        )
    body = model.body(body_name).id
    jac = np.zeros((6, model.nv))  # rows: translation, rotation
    ridge = REGULARISATION * np.eye(6)
    upper, lower = JOINT_POS_MAX - LIMIT_MARGIN, JOINT_POS_MIN + LIMIT_MARGIN
    q = np.array(q_start, dtype=np.float64)
    qd = np.zeros(7)
    dt = 1e-3
    best = np.inf
    err_sq = np.inf
    iterations = 0
    while True:
        q_previous = q
        # np.minimum / np.maximum: np.clip's dispatch costs more than these small arrays
        q = np.minimum(np.maximum(q + dt * qd, JOINT_POS_MIN), JOINT_POS_MAX)
        data.qpos[:7] = q
        # the body pose and its Jacobian need the kinematics only, not the whole forward pass
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        pos, quat = data.xpos[body].copy(), data.xquat[body].copy()
        if np.linalg.norm(quat - quat_target) > np.linalg.norm(quat + quat_target):
            quat = -quat
        pos_err = np.minimum(np.maximum(pos_target - pos, -0.1), 0.1)
        rot_err = np.minimum(np.maximum(quaternion_error(quat, quat_target), -0.5), 0.5)
        err_sq = float(np.sum(pos_err**2) + np.sum((quat - quat_target) ** 2))
        if err_sq > best:  # overshoot: retry from the previous iterate with a shorter step
            q = q_previous
            dt *= 0.7
            continue
        dt *= 1.025
        if err_sq < tolerance or iterations > max_iterations:
            break
        best = err_sq
        mujoco.mj_jacBody(model, data, jac[:3], jac[3:], body)
        jac_arm = jac[:, :7].copy()  # contiguous like the stacked array it replaces: same products
        qd_null = NULL_GAINS * (HOME_POSTURE - q)
        high = q > upper
        low = q < lower
        qd_null[high] += LIMIT_GAIN * (upper - q)[high]
        qd_null[low] += LIMIT_GAIN * (lower - q)[low]
        gram = jac_arm @ jac_arm.T + ridge
        task = np.concatenate([pos_err, rot_err])
        qd = jac_arm.T @ np.linalg.solve(gram, TASK_GAINS * task - jac_arm @ qd_null) + qd_null
        iterations += 1
    data.qpos[:7] = q
    mujoco.mj_forward(model, data)
    return IKResult(qpos=q.copy(), squared_error=err_sq, iterations=iterations)
