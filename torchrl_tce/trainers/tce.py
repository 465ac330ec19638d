"""TCE training loop: collector -> critic targets and segments -> critic epochs -> policy epochs."""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_tce.envs import make_env
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.normalization import RunningNorm
from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import TCELoss
from torchrl_tce.projections import make_projection
from torchrl_tce.trainers.checkpoint import load_checkpoint, save_atomic, write_text_atomic
from torchrl_tce.trainers.config import RunConfig, to_dict
from torchrl_tce.trainers.plotting import plot_learning_curve
from torchrl_tce.transforms import SegmentSampler

_ACTIVATIONS = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU}
HISTORY_FIELDS = [
    "iteration", "env_steps", "train_success", "train_return", "eval_success", "eval_return",
    "collect_s", "update_s", "loss_critic", "loss_objective", "loss_trust_region", "entropy",
    "ratio_mean", "kl_mean_before", "kl_cov_before", "frac_mean_projected", "frac_cov_projected",
    "policy_lr",
]


@dataclass
class TaskInfo:
    """What the trainer needs to know about a task (read from one local env)."""

    dt: float
    num_steps: int
    num_dof: int
    context_dim: int
    state_dim: int


def task_info(env) -> TaskInfo:
    task = env.task
    return TaskInfo(
        dt=float(task.dt),
        num_steps=int(task.max_episode_steps),
        num_dof=int(task.num_dof),
        context_dim=int(env.observation_spec["observation"].shape[-1]),
        state_dim=int(env.observation_spec["step_obs"].shape[-1]),
    )


class TCETrainer:
    """Builds every component of a TCE run from a :class:`RunConfig` and trains it.

    Outputs under ``cfg.log.out_dir``: ``checkpoint.pt`` (atomic, every
    ``checkpoint_every_iters`` iterations and at the end), ``history.csv``, ``config.yaml``,
    ``learning_curve.png`` and the TorchRL logger's files under ``logs/``. With
    ``cfg.resume`` an existing checkpoint in ``out_dir`` is continued.
    """

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.out_dir = Path(cfg.log.out_dir)
        torch.manual_seed(cfg.seed)
        self.env_fn = functools.partial(make_env, cfg.env.name, **dict(cfg.env.task_kwargs))
        self.eval_env = self.env_fn()
        self.eval_env.set_seed(cfg.seed + 100_000)
        self.info = task_info(self.eval_env)
        info = self.info
        mp = cfg.mp
        self.prodmp = ProDMP(
            num_dof=info.num_dof, num_basis=mp.num_basis, tau=mp.tau, delay=mp.delay,
            alpha_phase=mp.alpha_phase, alpha=mp.alpha,
            basis_bandwidth_factor=mp.basis_bandwidth_factor, num_basis_outside=mp.num_basis_outside,
            weights_scale=mp.weights_scale, goal_scale=mp.goal_scale,
            auto_scale_basis=mp.auto_scale_basis, relative_goal=mp.relative_goal,
            disable_goal=mp.disable_goal, dt=info.dt,
        )
        if self.prodmp.max_time < info.num_steps * info.dt:
            raise ValueError(
                f"mp: the ProDMP covers {self.prodmp.max_time:.3g} s but an episode lasts "
                f"{info.num_steps * info.dt:.3g} s; increase mp.tau"
            )
        pc = cfg.policy
        self.policy_net = GaussianMPPolicyNet(
            info.context_dim, self.prodmp.num_params, hidden=pc.hidden,
            activation=_ACTIVATIONS[pc.activation], contextual_cov=pc.contextual_cov,
            init_std=pc.init_std, min_std=pc.min_std,
        )
        self.actor, self.policy = make_mp_actor(self.policy_net, self.prodmp, info.num_steps)
        cc = cfg.critic
        self.obs_norm = RunningNorm(info.state_dim)
        critic_net = nn.Sequential(
            self.obs_norm,
            MLP(in_features=info.state_dim, out_features=1, num_cells=list(cc.hidden),
                activation_class=_ACTIVATIONS[cc.activation]),
        )
        self.critic = TensorDictModule(critic_net, in_keys=["step_obs"], out_keys=["state_value"])
        pj = cfg.projection
        projection = make_projection(pj.name, eps_mean=pj.eps_mean, eps_cov=pj.eps_cov,
                                     trust_region_coef=pj.trust_region_coef)
        self.loss = TCELoss(
            self.actor.module[0],  # the TensorDictModule writing loc / scale_tril
            self.critic, self.prodmp, projection,
            entropy_coef=cfg.train.entropy_coef, segment_reg=cfg.train.segment_reg,
        )
        self.loss.make_value_estimator(gamma=cfg.advantage.gamma, lmbda=cfg.advantage.lmbda,
                                       mode=cfg.advantage.mode, normalize=cfg.advantage.normalize)
        self.sampler = SegmentSampler(info.num_steps, info.dt, cfg.segments.num_boundaries,
                                      mode=cfg.segments.mode, seed=cfg.seed)
        self.steps_per_iter = cfg.train.episodes_per_iter * info.num_steps
        self.num_iters = math.ceil(cfg.train.total_env_steps / self.steps_per_iter)
        final = cfg.train.lr_final_factor
        decay = lambda i: 1.0 - (1.0 - final) * min(i, self.num_iters) / self.num_iters  # noqa: E731
        self.policy_opt = torch.optim.Adam(self.policy_net.parameters(), lr=pc.lr)
        self.critic_opt = torch.optim.Adam(critic_net.parameters(), lr=cc.lr)
        self.policy_sched = torch.optim.lr_scheduler.LambdaLR(self.policy_opt, decay)
        self.critic_sched = torch.optim.lr_scheduler.LambdaLR(self.critic_opt, decay)
        self.iteration = 0
        self.env_steps = 0
        self.history: list[dict[str, Any]] = []
        self.logger = None
        self._logger_state = None
        if cfg.resume and (self.out_dir / "checkpoint.pt").is_file():
            self._restore(load_checkpoint(self.out_dir / "checkpoint.pt"))

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "history": self.history,
            "policy_net": self.policy_net.state_dict(),
            "critic": self.critic.state_dict(),
            "policy_opt": self.policy_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "policy_sched": self.policy_sched.state_dict(),
            "critic_sched": self.critic_sched.state_dict(),
            "sampler_rng": self.sampler.generator.get_state(),
            "torch_rng": torch.get_rng_state(),
            "logger": self.logger.state_dict() if hasattr(self.logger, "state_dict") else None,
            "config": to_dict(self.cfg),
        }

    def _restore(self, state: dict[str, Any]) -> None:
        self.iteration = int(state["iteration"])
        self.env_steps = int(state["env_steps"])
        self.history = list(state["history"])
        self.policy_net.load_state_dict(state["policy_net"])
        self.critic.load_state_dict(state["critic"])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.policy_sched.load_state_dict(state["policy_sched"])
        self.critic_sched.load_state_dict(state["critic_sched"])
        self.sampler.generator.set_state(state["sampler_rng"])
        torch.set_rng_state(state["torch_rng"])
        self._logger_state = state.get("logger")

    def save_checkpoint(self) -> Path:
        path = save_atomic(self.state_dict(), self.out_dir / "checkpoint.pt")
        self._write_history()
        return path

    def _write_history(self) -> None:
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=HISTORY_FIELDS, extrasaction="ignore")
        writer.writeheader()
        for row in self.history:
            writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in HISTORY_FIELDS})
        write_text_atomic(buffer.getvalue(), self.out_dir / "history.csv")

    # ------------------------------------------------------------ pieces
    def _make_collector(self):
        cfg = self.cfg
        # fresh, reproducible episodes after a resume
        seed = cfg.seed + 1000 * self.iteration
        kwargs = dict(policy=self.policy, frames_per_batch=cfg.train.episodes_per_iter,
                      total_frames=-1, exploration_type=ExplorationType.RANDOM,
                      auto_register_policy_transforms=False)
        if cfg.env.num_workers == 0:
            collector = Collector(self.env_fn, **kwargs)
        else:
            # workers keep their own copy of the weights until update_policy_weights_()
            schemes = {"policy": SharedMemWeightSyncScheme(atomic=True)}
            collector = MultiSyncCollector([self.env_fn] * cfg.env.num_workers,
                                           weight_sync_schemes=schemes, **kwargs)
        collector.set_seed(seed)
        return collector

    def _prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """Critic statistics, value targets, segments, advantages and old log-probs."""
        valid = batch.get(("next", "step", "valid"))
        state_valid = torch.cat([torch.ones_like(valid[..., :1]), valid], dim=-1)
        self.obs_norm.update(batch.get(("next", "step_obs")), state_valid)
        self.sampler(batch)
        with torch.no_grad():
            self.loss.value_estimator(batch)
            self.loss.old_segment_log_prob(batch)
        return batch

    @staticmethod
    def _minibatches(batch: TensorDictBase, count: int):
        if count == 1:
            yield batch
            return
        order = torch.randperm(batch.shape[0])
        for chunk in order.chunk(count):
            yield batch[chunk]

    def _clip(self, params) -> None:
        if self.cfg.train.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(params, self.cfg.train.max_grad_norm)

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        cfg = self.cfg
        stats: dict[str, float] = {}
        critic_params = list(self.critic.parameters())
        for _ in range(cfg.critic.epochs):
            for mb in self._minibatches(batch, cfg.critic.minibatches):
                loss = self.loss.critic_loss(mb)["loss_critic"]
                self.critic_opt.zero_grad(set_to_none=True)
                loss.backward()
                self._clip(critic_params)
                self.critic_opt.step()
                stats["loss_critic"] = float(loss.detach())
        policy_params = list(self.policy_net.parameters())
        out = None
        for _ in range(cfg.policy.epochs):
            for mb in self._minibatches(batch, cfg.policy.minibatches):
                out = self.loss.actor_loss(mb, step=self.iteration)
                total = out["loss_objective"] + out["loss_trust_region"] + out["loss_entropy"]
                if not torch.isfinite(total):
                    raise FloatingPointError(
                        f"non-finite policy loss at iteration {self.iteration}: {dict(out.items())}"
                    )
                self.policy_opt.zero_grad(set_to_none=True)
                total.backward()
                self._clip(policy_params)
                self.policy_opt.step()
        if out is not None:
            for key in ("loss_objective", "loss_trust_region", "entropy", "ratio_mean",
                        "kl_mean_before", "kl_cov_before", "frac_mean_projected",
                        "frac_cov_projected"):
                if key in out.keys():
                    stats[key] = float(out[key].detach())
        self.policy_sched.step()
        self.critic_sched.step()
        return stats

    @torch.no_grad()
    def evaluate(self, episodes: int | None = None, seed: int | None = None) -> tuple[float, float]:
        """Deterministic (mean-parameter) episodes: ``(success rate, mean return)``.

        ``seed`` re-seeds the evaluation env first (the same seed gives the same contexts).
        """
        episodes = episodes or self.cfg.eval.episodes
        if seed is not None:
            self.eval_env.set_seed(seed)
        successes, returns = [], []
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            for _ in range(episodes):
                td = self.eval_env.rollout(1, self.policy)
                successes.append(float(td["next", "success"].float().mean()))
                returns.append(float(td["next", "reward"].sum()))
        return sum(successes) / episodes, sum(returns) / episodes

    def _log(self, row: dict[str, Any]) -> None:
        if self.logger is None:
            return
        for key, value in row.items():
            if key not in ("iteration", "env_steps") and value is not None:
                self.logger.log_scalar(key, float(value), step=row["env_steps"])

    def _open_logger(self) -> None:
        if self.cfg.log.logger == "none":
            return
        from torchrl.record.loggers import get_logger

        kwargs = {"state_dict": self._logger_state} if self._logger_state else {}
        self.logger = get_logger(self.cfg.log.logger, logger_name=str(self.out_dir / "logs"),
                                 experiment_name=self.cfg.experiment, **kwargs)

    # ------------------------------------------------------------ loop
    def train(self) -> list[dict[str, Any]]:
        cfg = self.cfg
        self.out_dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(OmegaConf.to_yaml(OmegaConf.create(to_dict(cfg))), self.out_dir / "config.yaml")
        self._open_logger()
        if self.iteration >= self.num_iters:
            # a finished run; a kill between the last checkpoint and the final evaluation
            # leaves only the evaluation to do
            if cfg.eval.final_episodes and not self._final_evaluation_done():
                self.final_evaluation()
            return self.history
        from tqdm.auto import tqdm

        bar = tqdm(total=self.num_iters * self.steps_per_iter, initial=self.env_steps, unit="step",
                   disable=not cfg.log.progress_bar, dynamic_ncols=True)
        collector = self._make_collector()
        try:
            start = time.perf_counter()
            for batch in collector:
                collect_s = time.perf_counter() - start
                batch = batch.reshape(-1)
                tick = time.perf_counter()
                self._prepare(batch)
                stats = self.update(batch)
                collector.update_policy_weights_()
                update_s = time.perf_counter() - tick
                self.iteration += 1
                self.env_steps += batch.shape[0] * self.info.num_steps
                row = {
                    "iteration": self.iteration,
                    "env_steps": self.env_steps,
                    "train_success": float(batch["next", "success"].float().mean()),
                    "train_return": float(batch["next", "reward"].mean()),
                    "eval_success": None,
                    "eval_return": None,
                    "collect_s": collect_s,
                    "update_s": update_s,
                    "policy_lr": self.policy_opt.param_groups[0]["lr"],
                    **stats,
                }
                last = self.iteration >= self.num_iters
                if cfg.eval.every_iters and (self.iteration % cfg.eval.every_iters == 0 or last):
                    row["eval_success"], row["eval_return"] = self.evaluate()
                self.history.append(row)
                self._log(row)
                bar.update(batch.shape[0] * self.info.num_steps)
                shown = row["eval_success"] if row["eval_success"] is not None else row["train_success"]
                bar.set_postfix(it=self.iteration, success=f"{shown:.2f}",
                                ret=f"{row['train_return']:.1f}")
                if last or self.iteration % cfg.log.checkpoint_every_iters == 0:
                    self.save_checkpoint()
                else:
                    self._write_history()
                if last:
                    break
                start = time.perf_counter()
        finally:
            collector.shutdown()
            bar.close()
        self._write_history()
        plot_learning_curve(self.history, self.out_dir / "learning_curve.png",
                            title=f"TCE on {cfg.env.name} (seed {cfg.seed})")
        if cfg.eval.final_episodes:
            self.final_evaluation()
        return self.history

    def _final_evaluation_done(self) -> bool:
        path = self.out_dir / "final_eval.json"
        return path.exists() and json.loads(path.read_text()).get("env_steps") == self.env_steps

    def final_evaluation(self) -> dict[str, Any]:
        """Deterministic evaluation of the current policy on ``eval.final_episodes`` episodes
        drawn from ``eval.final_seed`` (the same contexts for every run), written atomically to
        ``final_eval.json``."""
        cfg = self.cfg.eval
        success, ret = self.evaluate(episodes=cfg.final_episodes, seed=cfg.final_seed)
        result = {"env": self.cfg.env.name, "seed": self.cfg.seed, "env_steps": self.env_steps,
                  "iteration": self.iteration, "episodes": cfg.final_episodes,
                  "eval_seed": cfg.final_seed, "success": success, "return": ret}
        write_text_atomic(json.dumps(result, indent=2) + "\n", self.out_dir / "final_eval.json")
        return result
