"""TCE training loop: collector -> critic targets and segments -> critic epochs -> policy epochs."""

from __future__ import annotations

import contextlib
import copy
import csv
import functools
import io
import json
import math
import time
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_tce.envs import drop_reset_copies, make_env
from torchrl_tce.layout import require
from torchrl_tce.trainers.builder import STEP_OBS_KEY, make_tce, num_iterations
from torchrl_tce.trainers.checkpoint import load_checkpoint, save_atomic, write_text_atomic
from torchrl_tce.trainers.config import RunConfig, to_dict
from torchrl_tce.trainers.plotting import plot_learning_curve
from torchrl_tce.trainers.reference_update import reference_update

HISTORY_FIELDS = [
    "iteration", "env_steps", "train_success", "train_return", "eval_success", "eval_return",
    "collect_s", "update_s", "loss_critic", "loss_objective", "loss_trust_region", "entropy",
    "ratio_mean", "kl_mean_before", "kl_cov_before", "frac_mean_projected", "frac_cov_projected",
    "segments_valid", "policy_lr",
]
POLICY_STATS = ("loss_objective", "loss_trust_region", "entropy", "ratio_mean", "kl_mean_before",
                "kl_cov_before", "frac_mean_projected", "frac_cov_projected", "segments_valid")
#: the envs' dtype: collection and evaluation run a policy copy in it (train.dtype: the learner's)
COLLECT_DTYPE = torch.float32


def linear_lr_factor(iteration: int, final: float, horizon: int) -> float:
    """Learning-rate factor after ``iteration`` updates: 1 -> ``final`` over ``horizon``, then flat."""
    return 1.0 - (1.0 - final) * min(iteration, horizon) / horizon


@contextlib.contextmanager
def torch_threads(num_threads: int):
    """Runs the block with ``num_threads`` intra-op threads and restores the count found."""
    previous = torch.get_num_threads()
    if num_threads != previous:
        torch.set_num_threads(num_threads)
    try:
        yield
    finally:
        if torch.get_num_threads() != previous:
            torch.set_num_threads(previous)


class TCETrainer:
    """Builds every component of a TCE run from a :class:`RunConfig` (:func:`make_tce`) and trains it.

    Collection runs on CPU (``env.num_workers`` worker processes, or in-process for 0) with a
    float32 CPU copy of the policy; the updates run on ``cfg.device`` in ``cfg.train.dtype``,
    with minibatches drawn without replacement by a TorchRL replay buffer's sampler, and the copy
    is synchronised after every update. The update uses every thread torch had before the
    collector started (a ``MultiSyncCollector`` keeps cores minus workers for this process; its
    workers wait during the update) and gives them back for collection.

    Outputs under ``cfg.log.out_dir``: ``checkpoint.pt`` (atomic, every
    ``checkpoint_every_iters`` iterations and at the end), ``history.csv``, ``config.yaml``,
    ``learning_curve.png`` and the TorchRL logger's files under ``logs/``. With
    ``cfg.resume`` an existing checkpoint in ``out_dir`` is continued.

    Reproducibility: two runs of the same config and seed are identical, bit for bit, on the
    same machine and software, in-process and with worker processes (every worker's env and
    torch generator are seeded; docs/design.md §7).
    """

    #: True: :meth:`update` runs the reference loop (``trainers/reference_update.py``: replay
    #: buffers holding the data, the loss's tensordict entry points for every minibatch), which
    #: computes the same as the default path, slower; kept for the tests and benchmarks.
    reference_update: bool = False

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.out_dir = Path(cfg.log.out_dir)
        self.device = torch.device(cfg.device)
        torch.manual_seed(cfg.seed)
        self.eval_env = self._env_fn(cfg.seed + 100_000)()
        self.tce = make_tce(cfg, env=self.eval_env, device=self.device)
        tce = self.tce
        self.info, self.prodmp, self.policy_net = tce.info, tce.prodmp, tce.policy_net
        self.critic, self.obs_norm, self.loss, self.sampler = tce.critic, tce.obs_norm, tce.loss, tce.sampler
        # the collectors' (and the evaluation's) policy: a copy synchronised after updates
        self.collect_policy = copy.deepcopy(tce.policy).to(device="cpu", dtype=COLLECT_DTYPE)
        self.steps_per_iter = cfg.train.episodes_per_iter * self.info.num_steps
        self.num_iters = num_iterations(cfg, self.info)
        decay = functools.partial(linear_lr_factor, final=cfg.train.lr_final_factor,
                                  horizon=cfg.train.lr_schedule_iters or self.num_iters)
        # foreach: one kernel per op for all tensors (CPU's default loops over them); same numbers
        self.policy_opt = torch.optim.Adam(self.policy_net.parameters(), lr=cfg.policy.lr,
                                           weight_decay=cfg.policy.weight_decay, foreach=True)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic.lr,
                                           weight_decay=cfg.critic.weight_decay, foreach=True)
        self.policy_sched = torch.optim.lr_scheduler.LambdaLR(self.policy_opt, decay)
        self.critic_sched = torch.optim.lr_scheduler.LambdaLR(self.critic_opt, decay)
        episodes = cfg.train.episodes_per_iter
        self.critic_buffer = self._minibatch_buffer(episodes, cfg.critic.minibatches)
        self.policy_buffer = self._minibatch_buffer(episodes, cfg.policy.minibatches)
        self.iteration = 0
        self.env_steps = 0
        self.history: list[dict[str, Any]] = []
        self.logger = None
        self._logger_state = None
        if cfg.resume and (self.out_dir / "checkpoint.pt").is_file():
            self._restore(load_checkpoint(self.out_dir / "checkpoint.pt"))

    @property
    def policy(self):
        """The learner's policy (actor + ProDMP) on ``cfg.device``."""
        return self.tce.policy

    def _env_fn(self, seed: int):
        """A picklable env factory whose env draws its first episode from ``seed``."""
        return functools.partial(make_env, self.cfg.env.name, seed=seed, **dict(self.cfg.env.task_kwargs))

    def _minibatch_buffer(self, episodes: int, minibatches: int) -> TensorDictReplayBuffer:
        # as TorchRL's PPO: one pass without replacement over the batch per epoch
        return TensorDictReplayBuffer(
            storage=LazyTensorStorage(episodes, device=self.device),
            sampler=SamplerWithoutReplacement(),
            batch_size=math.ceil(episodes / minibatches),
        )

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
            "sampler_rng": self.sampler.generator.get_state() if self.sampler.generator else None,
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
        self._sync_collect_policy()
        if self.sampler.generator is not None:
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
        # fresh, reproducible episodes after a resume: every worker's env draws its own stream
        seed = cfg.seed + 1000 * self.iteration
        kwargs = dict(policy=self.collect_policy, frames_per_batch=cfg.train.episodes_per_iter,
                      total_frames=-1, exploration_type=ExplorationType.RANDOM,
                      auto_register_policy_transforms=False, postproc=drop_reset_copies())
        if cfg.env.num_workers == 0:
            collector = Collector(self._env_fn(seed), **kwargs)
        else:
            # workers keep their own copy of the weights until update_policy_weights_()
            schemes = {"policy": SharedMemWeightSyncScheme(atomic=True)}
            env_fns = [self._env_fn(seed + 100 * worker) for worker in range(cfg.env.num_workers)]
            collector = MultiSyncCollector(env_fns, weight_sync_schemes=schemes, **kwargs)
        collector.set_seed(seed)  # also seeds torch in every worker (the policy's samples)
        return collector

    def _sync_collect_policy(self, collector=None) -> None:
        """Copies the learner's weights into the CPU policy (and the collector's workers)."""
        self.collect_policy.load_state_dict(self.tce.policy.state_dict())
        if collector is not None:
            collector.update_policy_weights_()

    def _clip(self, params) -> None:
        if self.cfg.train.max_grad_norm is not None:
            nn.utils.clip_grad_norm_(params, self.cfg.train.max_grad_norm)

    def _step(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, params: list) -> None:
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self._clip(params)
        optimizer.step()

    def _policy_total(self, out: TensorDictBase) -> torch.Tensor:
        total = out["loss_objective"] + out["loss_trust_region"] + out["loss_entropy"]
        if not torch.isfinite(total):
            raise FloatingPointError(
                f"non-finite policy loss at iteration {self.iteration}: {dict(out.items())}"
            )
        return total

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Critic epochs, then policy epochs, on a prepared batch (:meth:`TCEComponents.prepare`)."""
        self.loss.iteration.fill_(self.iteration)
        if self.reference_update:
            stats = reference_update(self, batch)
        else:
            stats = {**self._critic_epochs(batch), **self._policy_epochs(batch)}
        self.policy_sched.step()
        self.critic_sched.step()
        return stats

    def _minibatches(self, buffer: TensorDictReplayBuffer, epochs: int, size: int):
        """Episode indices of the minibatches of ``epochs`` passes over a batch of ``size``,
        reshuffled every pass by the buffer's sampler (which stores only the indices)."""
        buffer.empty()
        buffer.extend(TensorDict({"episode": torch.arange(size, device=self.device)}, [size]))
        for _ in range(epochs):
            for minibatch in buffer:
                yield minibatch["episode"]

    def _critic_epochs(self, batch: TensorDictBase) -> dict[str, float]:
        """The critic's loss on every minibatch, its input normalised once (it is fixed here)."""
        keys = self.loss.tensor_keys
        with torch.no_grad():
            states = self.tce.obs_norm(require(batch, STEP_OBS_KEY, "the episodic env"))
        targets = require(batch, keys.value_target, "the value estimator")
        valid = require(batch, keys.valid, "the episodic env")
        params = list(self.critic.parameters())
        loss = None
        for index in self._minibatches(self.critic_buffer, self.cfg.critic.epochs, batch.shape[0]):
            values = self.tce.critic_mlp(states[index])[..., :-1, :]
            loss = self.loss.critic_loss_from_values(values, targets[index], valid[index])["loss_critic"]
            self._step(self.critic_opt, loss, params)
        return {} if loss is None else {"loss_critic": float(loss.detach())}

    def _policy_epochs(self, batch: TensorDictBase) -> dict[str, float]:
        """The policy's loss on every minibatch of the batch's :meth:`TCELoss.actor_inputs`."""
        inputs = self.loss.actor_inputs(batch)
        params = list(self.policy_net.parameters())
        out = None
        for index in self._minibatches(self.policy_buffer, self.cfg.policy.epochs, batch.shape[0]):
            out = self.loss.actor_loss(inputs.select(index))
            self._step(self.policy_opt, self._policy_total(out), params)
        return self._policy_stats(out)

    @staticmethod
    def _policy_stats(out: TensorDictBase | None) -> dict[str, float]:
        if out is None:
            return {}
        return {key: float(out[key].detach()) for key in POLICY_STATS if key in out.keys()}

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
                td = self.eval_env.rollout(1, self.collect_policy)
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
        from tqdm import tqdm

        bar = tqdm(total=self.num_iters * self.steps_per_iter, initial=self.env_steps, unit="step",
                   disable=not cfg.log.progress_bar, dynamic_ncols=True)
        learner_threads = torch.get_num_threads()  # before the collector takes its share
        collector = self._make_collector()
        try:
            start = time.perf_counter()
            for batch in collector:
                collect_s = time.perf_counter() - start
                batch = batch.reshape(-1)
                tick = time.perf_counter()
                with torch_threads(learner_threads):
                    stats = self.update(self.tce.prepare(self.tce.to_learner(batch)))
                    self._sync_collect_policy(collector)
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
