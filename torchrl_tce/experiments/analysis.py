"""Motion analysis of a trained run, episodic or step-based alike: the smoothness of its
executed motions (jerk metrics of the tracked DoF's positions) and the correlation of its
sampled actions over time x DoF for one context."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_tce.evaluation.correlation import action_correlation, plot_action_correlation
from torchrl_tce.evaluation.smoothness import smoothness_metrics
from torchrl_tce.trainers.checkpoint import write_text_atomic

__all__ = ["analyze_run", "executed_trajectories", "sampled_actions", "smoothness_table"]


def _episodic(trainer) -> bool:
    return trainer.interaction.mode == "episodic"


@torch.no_grad()
def executed_trajectories(trainer, episodes: int, seed: int, stochastic: bool = False) -> list[torch.Tensor]:
    """The executed positions ``[T_i, D]`` of ``episodes`` episodes of the trainer's policy (the
    reset state first; an episode that ended early keeps its valid steps only)."""
    env, policy = trainer.eval_env, trainer.collect_policy
    env.set_seed(seed)
    mode = ExplorationType.RANDOM if stochastic else ExplorationType.DETERMINISTIC
    out = []
    with set_exploration_type(mode):
        for _ in range(episodes):
            if _episodic(trainer):
                td = env.rollout(1, policy)[0]
                step = td["next", "step"]
                valid = step["valid"].reshape(-1).bool()
                out.append(torch.cat([td["init_pos"][None], step["executed_pos"][valid]]).double())
            else:
                td = env.rollout(trainer.interaction.horizon, policy)
                out.append(torch.cat([td[0]["executed_pos"][None], td["next", "executed_pos"]]).double())
    return out


#: copies of a step-based task that :func:`sampled_actions` runs at once
SAMPLE_COPIES = 10


@torch.no_grad()
def sampled_actions(trainer, samples: int, seed: int) -> torch.Tensor:
    """``[samples, T, D]`` actions of the exploring policy from one start (the env seeded with
    ``seed`` for every sample): the desired trajectory of an episodic policy, the per-step
    actions of a step-based one (cut to the shortest episode; :data:`SAMPLE_COPIES` episodes at
    a time, as copies of one batched env)."""
    policy = trainer.collect_policy
    draws = []
    with set_exploration_type(ExplorationType.RANDOM):
        if _episodic(trainer):
            env = trainer.eval_env
            for _ in range(samples):
                env.set_seed(seed)
                draws.append(env.rollout(1, policy)[0]["action", "pos"])
        else:
            copies = min(samples, SAMPLE_COPIES)
            env = trainer.interaction.env_fn(None, copies)()
            for start in range(0, samples, copies):
                env.set_seed(seed, static_seed=True)
                # stops when the first copy's episode ends: the draws' common length
                td = env.rollout(trainer.interaction.horizon, policy)
                td = td.unsqueeze(0) if copies == 1 else td
                draws.extend(td["action"][: samples - start].unbind(0))
            env.close()
    length = min(d.shape[0] for d in draws)
    return torch.stack([d[:length] for d in draws]).double()


def smoothness_table(trajectories: list[torch.Tensor], dt: float) -> dict[str, float]:
    """The mean over episodes of every smoothness metric (each episode on its own length)."""
    rows = [smoothness_metrics(t[None], dt) for t in trajectories]
    return {key: sum(r[key] for r in rows) / len(rows) for key in rows[0]}


def analyze_run(trainer, out_dir: str | Path, episodes: int = 10, samples: int = 100, seed: int = 777,
                max_steps_shown: int = 50) -> dict:
    """Writes ``analysis.json`` (smoothness of deterministic episodes from the evaluation
    contexts of ``seed``) and ``action_correlation.png`` (``samples`` draws for the first of
    them; at most ``max_steps_shown`` evenly spaced steps per DoF) to ``out_dir``."""
    out_dir = Path(out_dir)
    dt = float(trainer.interaction.dt)
    trajectories = executed_trajectories(trainer, episodes, seed)
    actions = sampled_actions(trainer, samples, seed)
    stride = max(1, -(-actions.shape[1] // max_steps_shown))
    shown = actions[:, ::stride]
    corr = action_correlation(shown)
    steps, dof = shown.shape[1], shown.shape[2]
    lag1 = torch.stack([corr[d * steps + t, d * steps + t + 1] for d in range(dof) for t in range(steps - 1)])
    cfg = trainer.cfg
    plot_action_correlation(corr, dof, out_dir / "action_correlation.png",
                            title=f"{cfg.algorithm} on {cfg.env.name}: {samples} samples, every {stride} step(s)")
    result = {"algorithm": cfg.algorithm, "env": cfg.env.name, "env_steps": trainer.env_steps,
              "episodes": episodes, "eval_seed": seed, "dt": dt,
              "smoothness": smoothness_table(trajectories, dt),
              "action_correlation": {"samples": samples, "step_stride": stride,
                                     "mean_lag1_correlation": float(lag1.mean())}}
    write_text_atomic(json.dumps(result, indent=2) + "\n", out_dir / "analysis.json")
    return result
