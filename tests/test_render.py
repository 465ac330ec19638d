"""Videos of trained runs: ``python -m torchrl_tce.render`` offscreen, episodic and step-based."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tests.rendering import require_gl_backend
from torchrl_tce.render import write_video
from torchrl_tce.trainers import load_config, make_trainer

TINY = {
    "tce": ("configs/tce_box_pushing_dense.yaml", ["train.episodes_per_iter=2", "train.total_env_steps=200",
                                                   "policy.epochs=1", "critic.epochs=1"]),
    "ppo": ("configs/ppo_box_pushing_random_init_dense.yaml", ["step.steps_per_iter=160",
                                                               "train.total_env_steps=160"]),
}


def render(run_dir, out) -> None:
    """The render CLI in a fresh interpreter with a working GL backend; it must succeed."""
    env = require_gl_backend()
    proc = subprocess.run([sys.executable, "-m", "torchrl_tce.render", str(run_dir), "--episodes", "2",
                           "--width", "64", "--height", "48", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.mark.parametrize("algorithm", ["tce", "ppo"])
def test_render_writes_frames_that_show_the_motion(tmp_path, algorithm):
    import imageio.v2 as imageio

    path, overrides = TINY[algorithm]
    run_dir = tmp_path / algorithm
    cfg = load_config(path, [*overrides, "env.num_workers=0", "eval.every_iters=0", "eval.final_episodes=0",
                             f"log.out_dir={run_dir}", "log.logger=none", "log.progress_bar=false"])
    make_trainer(cfg).train()
    out = tmp_path / f"{algorithm}.gif"
    render(run_dir, out)
    frames = np.asarray(imageio.mimread(out))
    assert frames.shape == (2 * 101, 48, 64, 3)  # per episode: the reset and 100 control steps
    assert frames[0].std() > 10.0  # not blank
    assert np.abs(frames[1].astype(int) - frames[100].astype(int)).sum() > 1000  # the arm moved
    assert not np.array_equal(frames[0], frames[101])  # the second episode has another target


def test_render_errors(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "torchrl_tce.render", str(tmp_path)], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 2 and "holds no run" in proc.stderr
    with pytest.raises(ValueError, match=".gif or .mp4"):
        write_video([np.zeros((4, 4, 3), np.uint8)], tmp_path / "v.avi", fps=10)
    with pytest.raises(ValueError, match="no frames"):
        write_video([], tmp_path / "v.gif", fps=10)


def test_training_logs_evaluation_videos(tmp_path):
    import imageio.v2 as imageio
    import torch

    args = ["-m", "torchrl_tce.train", "--config", "configs/tce_box_pushing_dense.yaml", *TINY["tce"][1],
            "train.total_env_steps=400", "eval.every_iters=1", "eval.episodes=1", "eval.final_episodes=0",
            "env.num_workers=0", "log.video_every_iters=2", "log.video_size=[48,32]",
            f"log.out_dir={tmp_path}", "log.progress_bar=false"]
    proc = subprocess.run([sys.executable, *args], env=require_gl_backend(), capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    gif = np.asarray(imageio.mimread(tmp_path / "videos" / "eval_400.gif"))
    assert gif.shape == (101, 32, 48, 3) and gif[0].std() > 10
    logged = torch.load(next((tmp_path / "logs").rglob("eval_video_400.*")))
    assert logged.shape == (1, 101, 3, 32, 48) and logged.dtype == torch.uint8
    assert not (tmp_path / "videos" / "eval_200.gif").exists()  # every 2 iterations only


def test_video_logging_needs_evaluations():
    from torchrl_tce.trainers import ConfigError

    with pytest.raises(ConfigError, match="log.video_every_iters"):
        load_config("configs/tce_point_mass.yaml", ["log.video_every_iters=1", "eval.every_iters=0"])
    with pytest.raises(ConfigError, match="log.video_size"):
        load_config("configs/tce_point_mass.yaml", ["log.video_size=[8,8]"])
