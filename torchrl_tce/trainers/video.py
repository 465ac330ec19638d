"""Frames of a trainer's policy on its task (for ``python -m torchrl_tce.render`` and the
trainers' video logging): the task made with ``render_mode="rgb_array"`` inside a
:class:`~torchrl_tce.envs.recording.FrameRecorder`, episodic or step-based as the run is."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_tce.envs import make_env, make_task
from torchrl_tce.envs.recording import FrameRecorder
from torchrl_tce.trainers.config import episodic_env_options
from torchrl_tce.trainers.interaction import make_step_training_env

__all__ = ["record_episodes", "write_video"]


def record_episodes(trainer, episodes: int, seed: int, width: int, height: int,
                    stochastic: bool = False) -> tuple[list[np.ndarray], float]:
    """Frames of ``episodes`` episodes of the trainer's policy, and the task's ``dt``; the env is
    the one the run trains on (its context, invalid-trajectory rule and timing), made around a
    recording copy of the task."""
    cfg = trainer.cfg
    kwargs = dict(cfg.env.task_kwargs)
    task = make_task(cfg.env.name, render_mode="rgb_array", width=width, height=height, **kwargs)
    recorder = FrameRecorder(task)
    if trainer.interaction.mode == "step":
        env = make_step_training_env(cfg.env.name, gsde_dims=trainer.interaction.gsde_dims, task=recorder,
                                     gsde_resample_every=cfg.step.gsde_resample_every)
        steps = trainer.interaction.horizon
    else:
        env = make_env(cfg.env.name, task=recorder, **episodic_env_options(cfg))
        steps = 1
    env.set_seed(seed)
    recorder.frames.clear()  # seeding resets the task once before the episodes
    mode = ExplorationType.RANDOM if stochastic else ExplorationType.DETERMINISTIC
    with torch.no_grad(), set_exploration_type(mode):
        for _ in range(episodes):
            env.rollout(steps, trainer.collect_policy)
    env.close()
    return recorder.frames, float(task.dt)


def write_video(frames: list[np.ndarray], path: str | Path, fps: float) -> Path:
    """GIF (any install) or MP4 (with ``imageio-ffmpeg``), by the file's suffix."""
    import imageio.v2 as imageio

    path = Path(path)
    if not frames:
        raise ValueError("no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1000.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise RuntimeError("MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
                               "or write a .gif") from None
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    else:
        raise ValueError(f"video file must end in .gif or .mp4, got {path.name}")
    return path
