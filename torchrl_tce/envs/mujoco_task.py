"""What this library's MuJoCo tasks (box pushing, hopper jump, table tennis) share: render modes
and the offscreen renderer, MuJoCo's instability warnings and the check of a controller's
desired state."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np

__all__ = ["MujocoTaskEnv"]

RENDER_MODES = ["human", "rgb_array", "depth_array"]
_BADQACC, _BADQPOS, _BADQVEL = (
    int(mujoco.mjtWarning.mjWARN_BADQACC),
    int(mujoco.mjtWarning.mjWARN_BADQPOS),
    int(mujoco.mjtWarning.mjWARN_BADQVEL),
)


class MujocoTaskEnv(gym.Env):
    """Base of the MuJoCo tasks; a subclass sets ``self.model``, ``self.data`` and
    ``self.frame_skip`` and calls :meth:`_check_render_mode` first and :meth:`_open_renderer`
    once the model exists."""

    metadata = {"render_modes": RENDER_MODES, "render_fps": 50}
    model: mujoco.MjModel
    data: mujoco.MjData
    frame_skip: int
    mujoco_renderer = None

    @property
    def dt(self) -> float:
        """Duration of one env step (s): ``frame_skip`` physics steps."""
        return float(self.model.opt.timestep * self.frame_skip)

    def _check_render_mode(self, render_mode: str | None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode

    def _open_renderer(self, width: int, height: int, camera_name: str | None) -> None:
        from gymnasium.envs.mujoco.mujoco_rendering import MujocoRenderer

        self.mujoco_renderer = MujocoRenderer(
            self.model, self.data, width=width, height=height, camera_name=camera_name
        )

    def _warning_count(self) -> int:
        """MuJoCo's bad-acceleration/position/velocity warnings so far (a rise: unstable)."""
        number = self.data.warning.number  # read twice per step: scalar reads, no fancy index
        return int(number[_BADQACC] + number[_BADQPOS] + number[_BADQVEL])

    @staticmethod
    def _desired_state(des_pos, des_vel, num_dof: int) -> tuple[np.ndarray, np.ndarray]:
        """A controller's desired positions and velocities as float64 ``[num_dof]`` arrays."""
        des_pos = np.asarray(des_pos, dtype=np.float64)
        des_vel = np.asarray(des_vel, dtype=np.float64)
        if des_pos.shape != (num_dof,) or des_vel.shape != (num_dof,):
            raise ValueError(
                f"des_pos and des_vel must have shape ({num_dof},), got {des_pos.shape} and "
                f"{des_vel.shape}"
            )
        return des_pos, des_vel

    def render(self) -> np.ndarray | None:
        """Render the current frame according to ``render_mode``."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; nothing to render")
            return None
        return self.mujoco_renderer.render(self.render_mode)

    def close(self) -> None:
        if self.mujoco_renderer is not None:
            self.mujoco_renderer.close()
