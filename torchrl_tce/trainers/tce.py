"""The episodic training loop (TCE, BBRL): collector -> advantages -> critic epochs -> policy epochs."""

from __future__ import annotations

import copy
import functools
import math
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement

from torchrl_tce.trainers.base import COLLECT_DTYPE, Trainer, linear_lr_factor, torch_threads
from torchrl_tce.trainers.builder import num_iterations
from torchrl_tce.trainers.components import make_components
from torchrl_tce.trainers.config import RunConfig
from torchrl_tce.trainers.reference_update import reference_update

__all__ = ["TCETrainer", "linear_lr_factor", "torch_threads"]

POLICY_STATS = ("loss_objective", "loss_trust_region", "entropy", "ratio_mean", "kl_mean_before",
                "kl_cov_before", "frac_mean_projected", "frac_cov_projected", "entropy_bound",
                "frac_entropy_projected", "segments_valid")


class TCETrainer(Trainer):
    """Builds every component of an episodic run from a :class:`RunConfig` and trains it: TCE
    (:func:`make_tce`) or BBRL (:func:`make_bbrl`), by ``cfg.algorithm``.

    Collection runs on CPU (``env.num_workers`` worker processes, or in-process for 0) with a
    float32 CPU copy of the policy; the updates run on ``cfg.device`` in ``cfg.train.dtype``,
    with minibatches drawn without replacement by a TorchRL replay buffer's sampler, and the copy
    is synchronised after every update. The update uses every thread torch had before the
    collector started (a ``MultiSyncCollector`` keeps cores minus workers for this process; its
    workers wait during the update) and gives them back for collection.

    Outputs under ``cfg.log.out_dir``: ``checkpoint.pt`` (atomic, every
    ``checkpoint_every_iters`` iterations and at the end), ``history.csv``, ``config.yaml``,
    ``final_eval.json``,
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

    stat_fields = ["loss_critic", *POLICY_STATS, "policy_lr"]

    def __init__(self, cfg: RunConfig) -> None:
        super().__init__(cfg)
        if self.reference_update and cfg.algorithm != "tce":
            raise ValueError("reference_update exists for algorithm=tce only")
        self.tce = make_components(cfg, env=self.eval_env, device=self.device)
        tce = self.tce
        self.info, self.prodmp, self.policy_net = tce.info, tce.prodmp, tce.policy_net
        self.critic, self.loss = tce.critic, tce.loss
        # TCE only: the critic's input statistics and the segment sampler
        self.obs_norm = getattr(tce, "obs_norm", None)
        self.sampler = getattr(tce, "sampler", None)
        # the collectors' (and the evaluation's) policy: a copy synchronised after updates
        self.collect_policy = copy.deepcopy(tce.policy).to(device="cpu", dtype=COLLECT_DTYPE)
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
        self._learner_threads = torch.get_num_threads()
        self._resume_if_asked()

    @property
    def policy(self):
        """The learner's policy (actor + ProDMP) on ``cfg.device``."""
        return self.tce.policy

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
            **super().state_dict(),
            "policy_net": self.policy_net.state_dict(),
            "critic": self.critic.state_dict(),
            "policy_opt": self.policy_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "policy_sched": self.policy_sched.state_dict(),
            "critic_sched": self.critic_sched.state_dict(),
            "sampler_rng": self._sampler_generator.get_state() if self._sampler_generator else None,
        }

    def _restore(self, state: dict[str, Any]) -> None:
        super()._restore(state)
        self.policy_net.load_state_dict(state["policy_net"])
        self.critic.load_state_dict(state["critic"])
        self.policy_opt.load_state_dict(state["policy_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.policy_sched.load_state_dict(state["policy_sched"])
        self.critic_sched.load_state_dict(state["critic_sched"])
        self._sync_collect_policy()
        if self._sampler_generator is not None:
            self._sampler_generator.set_state(state["sampler_rng"])

    @property
    def _sampler_generator(self) -> torch.Generator | None:
        return getattr(self.sampler, "generator", None)

    # ------------------------------------------------------------ pieces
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
        """Critic epochs, then policy epochs, on a prepared batch (:meth:`EpisodicComponents.prepare`)."""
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
        """The critic's loss on every minibatch (:meth:`EpisodicComponents.critic_loss_fn`)."""
        loss_fn = self.tce.critic_loss_fn(batch)
        params = list(self.critic.parameters())
        loss = None
        for index in self._minibatches(self.critic_buffer, self.cfg.critic.epochs, batch.shape[0]):
            loss = loss_fn(index)
            self._step(self.critic_opt, loss, params)
        return {} if loss is None else {"loss_critic": float(loss.detach())}

    def _policy_epochs(self, batch: TensorDictBase) -> dict[str, float]:
        """The policy's loss on every minibatch of the batch's ``loss.actor_inputs``."""
        inputs = self.loss.actor_inputs(batch)
        params = list(self.policy_net.parameters())
        out = None
        for index in self._minibatches(self.policy_buffer, self.cfg.policy.epochs, batch.shape[0]):
            minibatch = inputs.select(index)
            out = self.loss.actor_loss(minibatch)
            self._step(self.policy_opt, self._policy_total(out), params)
            self.tce.after_policy_step(minibatch)
        return self._policy_stats(out)

    @staticmethod
    def _policy_stats(out: TensorDictBase | None) -> dict[str, float]:
        if out is None:
            return {}
        return {key: float(out[key].detach()) for key in POLICY_STATS if key in out.keys()}

    def update_from_batch(self, batch: TensorDictBase, collector) -> dict[str, float]:
        """Prepares the batch (advantages, segments), updates, and syncs the collectors, with
        every thread torch had before the collector started."""
        with torch_threads(self._learner_threads):
            stats = self.update(self.tce.prepare(self.tce.to_learner(batch.reshape(-1))))
            self._sync_collect_policy(collector)
        return {**stats, "policy_lr": self.policy_opt.param_groups[0]["lr"]}
