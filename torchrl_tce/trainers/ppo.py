"""The on-policy step-based loop (``algorithm: ppo | trpl | gsde``): collector -> GAE ->
``step.epochs`` passes of minibatches of TorchRL's ClipPPOLoss (ppo, gsde) or TRPLLoss (trpl)."""

from __future__ import annotations

import copy
import functools
import math
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.modules import ProbabilisticActor

from torchrl_tce.projections import kl_divergence
from torchrl_tce.trainers.base import COLLECT_DTYPE, Trainer, linear_lr_factor, torch_threads
from torchrl_tce.trainers.builder_step import make_on_policy_step
from torchrl_tce.trainers.config import RunConfig

__all__ = ["OnPolicyStepTrainer", "policy_kl"]

LOSS_STATS = ("loss_objective", "loss_critic", "loss_trust_region", "loss_entropy", "entropy",
              "kl_approx", "clip_fraction", "ratio_mean", "explained_variance", "kl_mean_before",
              "kl_cov_before", "frac_mean_projected", "frac_cov_projected")

# the policy's steps end once a minibatch's KL from the collecting policy passes this x target_kl
STOP_MARGIN = 1.5


@torch.no_grad()
def policy_kl(actor: ProbabilisticActor, batch: TensorDictBase, loc_key="loc", scale_key="scale") -> float:
    """Mean over ``batch`` of ``KL(pi || pi_old)`` between the actor's diagonal Gaussian and
    the collecting policy's, whose ``loc`` / ``scale`` the batch holds (closed form, the
    projections' :func:`~torchrl_tce.projections.kl_divergence`)."""
    new = actor.get_dist_params(batch.clone(False))
    kl = kl_divergence(new[loc_key], new[scale_key], batch[loc_key], batch[scale_key], diagonal=True)
    return float(kl.mean())


class OnPolicyStepTrainer(Trainer):
    """PPO, TRPL and gSDE on the step-based tasks.

    Every iteration collects ``step.steps_per_iter`` control steps (``env.num_workers``
    processes), computes GAE (``step.gamma``, ``step.gae_lambda``) with the critic, then runs
    ``step.epochs`` passes of minibatches of ``step.minibatch_size`` transitions (drawn without
    replacement by a TorchRL sampler) on the sum of the loss's ``loss_*`` terms, one Adam
    optimiser with the policy's and the critic's learning rates, decayed linearly by
    ``train.lr_final_factor``. The observation statistics (``step.normalize_obs``) start from
    random-action episodes and are updated after the epochs, so a batch is learnt with the
    statistics it was collected with; the collectors get them with the weights.

    With ``step.target_kl`` (ppo, gsde), before each gradient step the KL from the collecting
    policy is measured on the minibatch (:func:`policy_kl`), and the policy's steps end once it
    passes ``1.5 x target_kl``; the update ends there, or with ``step.critic_after_kl_stop``
    the remaining minibatches train the critic alone. ``update_steps`` logs the policy's
    gradient steps in an update, ``critic_steps`` the critic's, ``kl_update`` the last KL
    measured.
    """

    stat_fields = [*LOSS_STATS, "update_steps", "critic_steps", "kl_update", "policy_lr"]

    def __init__(self, cfg: RunConfig) -> None:
        super().__init__(cfg)
        self.parts = make_on_policy_step(cfg, env=self.eval_env, device=self.device)
        parts = self.parts
        self.loss, self.obs_norm = parts.loss, parts.obs_norm
        self.policy = parts.policy
        self.collect_policy = copy.deepcopy(parts.policy).to(device="cpu", dtype=COLLECT_DTYPE)
        self.num_iters = math.ceil(cfg.train.total_env_steps / self.steps_per_iter)
        groups = [{"params": list(parts.actor.parameters()), "lr": cfg.policy.lr,
                   "weight_decay": cfg.policy.weight_decay},
                  {"params": list(parts.critic.parameters()), "lr": cfg.critic.lr,
                   "weight_decay": cfg.critic.weight_decay}]
        self.params = [p for g in groups for p in g["params"]]
        self.optimizer = torch.optim.Adam(groups, foreach=True)
        decay = functools.partial(linear_lr_factor, final=cfg.train.lr_final_factor,
                                  horizon=cfg.train.lr_schedule_iters or self.num_iters)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, decay)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(self.steps_per_iter, device=self.device),
            sampler=SamplerWithoutReplacement(), batch_size=cfg.step.minibatch_size,
        )
        self._learner_threads = torch.get_num_threads()
        if self.obs_norm is not None:
            self._init_obs_stats()
        self._resume_if_asked()

    @torch.no_grad()
    def _init_obs_stats(self) -> None:
        """Starts the observation statistics from two episodes' worth of random actions (on an
        env of its own seed), so the first update does not learn on raw observations that the
        next one sees normalised."""
        env = self._env_fn(self.cfg.seed + 200_000)()
        self.obs_norm.update(env.rollout(2 * self.interaction.horizon, break_when_any_done=False)["observation"])
        env.close()
        self._sync_collect_policy()

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "policy": self.policy.state_dict(),
                "critic": self.parts.critic.state_dict(), "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict()}

    def _restore(self, state: dict[str, Any]) -> None:
        super()._restore(state)
        self.policy.load_state_dict(state["policy"])
        self.parts.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self._sync_collect_policy()

    # ------------------------------------------------------------ update
    def to_learner(self, batch: TensorDictBase) -> TensorDictBase:
        """The collected batch on the learner's device and in its dtype (time stays last)."""
        dtype = self.parts.dtype
        batch = batch.to(self.device)
        return batch.apply(lambda x: x.to(dtype) if x.is_floating_point() else x)

    def _total(self, out: TensorDictBase) -> torch.Tensor:
        total = sum(value for key, value in out.items() if key.startswith("loss_"))
        if not torch.isfinite(total):
            raise FloatingPointError(f"non-finite loss at iteration {self.iteration}: {dict(out.items())}")
        return total

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """GAE on the whole batch, then the epochs of minibatch steps."""
        with torch.no_grad():
            self.loss.value_estimator(batch)
        flat = batch.reshape(-1)
        self.buffer.empty()
        self.buffer.extend(flat)
        out, steps, critic_steps, kl = None, 0, 0, None
        target_kl, policy_stopped = self.cfg.step.target_kl, False
        minibatches = (minibatch for _ in range(self.cfg.step.epochs) for minibatch in self.buffer)
        for minibatch in minibatches:
            if target_kl is not None and not policy_stopped:
                kl = policy_kl(self.parts.actor, minibatch)
                policy_stopped = kl > STOP_MARGIN * target_kl
                if policy_stopped and not self.cfg.step.critic_after_kl_stop:
                    break
            if policy_stopped:  # the actor's gradients stay None, so Adam leaves it as it is
                total, _, explained_variance = self.loss.loss_critic(minibatch.clone(False))
                total = self._total({"loss_critic": total.mean()})
                critic_only = {"loss_critic": total.detach(), "explained_variance": explained_variance}
            else:
                out = self.loss(minibatch)
                total = self._total(out)
                steps += 1
            self.optimizer.zero_grad(set_to_none=True)
            total.backward()
            if self.cfg.train.max_grad_norm is not None:
                nn.utils.clip_grad_norm_(self.params, self.cfg.train.max_grad_norm)
            self.optimizer.step()
            critic_steps += 1
        self.scheduler.step()
        if self.obs_norm is not None:
            self.obs_norm.update(flat["observation"])
        stats = {"update_steps": float(steps), "critic_steps": float(critic_steps)}
        if kl is not None:
            stats["kl_update"] = kl
        if out is None:
            return stats
        stats.update({key: float(out[key].detach()) for key in LOSS_STATS if key in out.keys()})
        if critic_steps > steps:  # the critic's figures of its last (critic-only) step
            stats.update({key: float(value) for key, value in critic_only.items() if value is not None})
        if "mean_ratio" in out.keys():  # ClipPPOLoss's name for the column TRPL and TCE write
            stats["ratio_mean"] = float(out["mean_ratio"].detach())
        return stats

    def update_from_batch(self, batch: TensorDictBase, collector) -> dict[str, float]:
        with torch_threads(self._learner_threads):
            stats = self.update(self.to_learner(batch))
            self._sync_collect_policy(collector)
        return {**stats, "policy_lr": self.optimizer.param_groups[0]["lr"]}
