"""Builds the BBRL components of a run from its config (the same pieces as TCE's, a context
critic and :class:`~torchrl_tce.objectives.BBRLLoss`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase

from torchrl_tce.envs import make_env
from torchrl_tce.layout import require
from torchrl_tce.modules.policy import make_mp_actor
from torchrl_tce.objectives import BBRLActorInputs, BBRLLoss
from torchrl_tce.trainers.builder import (
    EpisodicComponents,
    make_critic_mlp,
    make_policy_net,
    make_prodmp,
    make_projection_of,
    num_iterations,
    task_info,
)
from torchrl_tce.trainers.config import DTYPES, RunConfig, episodic_env_kwargs

__all__ = ["BBRLComponents", "make_bbrl"]

CONTEXT_KEY = "observation"
CONTEXT_VALUE_KEY = "state_value"


@dataclass
class BBRLComponents(EpisodicComponents):
    """The BBRL pieces of a run (see :func:`make_bbrl`): the :class:`EpisodicComponents` with
    ``critic`` the context critic (``observation`` -> ``state_value``, the raw context as the
    official BBRL) and ``loss`` a :class:`~torchrl_tce.objectives.BBRLLoss`."""

    @torch.no_grad()
    def prepare(self, batch: TensorDictBase) -> TensorDictBase:
        """Advantages ``R - V(context)`` and value targets (the returns), in place."""
        self.loss.value_estimator(batch)
        return batch

    def critic_loss_fn(self, batch: TensorDictBase):
        keys = self.loss.tensor_keys
        context = require(batch, CONTEXT_KEY, "the episodic env")
        target = require(batch, keys.value_target, "the value estimator")
        net = self.critic.module

        def loss_fn(index: torch.Tensor) -> torch.Tensor:
            return self.loss.critic_loss_from_values(net(context[index]), target[index])["loss_critic"]

        return loss_fn

    def after_policy_step(self, inputs: BBRLActorInputs) -> None:
        """``set_variance``: the shared covariance becomes the projection of the stepped one."""
        if self.loss.set_variance:
            self.policy_net.set_shared_scale_tril(self.loss.projected_scale_tril(inputs))


def make_bbrl(cfg: RunConfig, env: EnvBase | None = None,
              device: str | torch.device | None = None) -> BBRLComponents:
    """The BBRL components of ``cfg`` (``algorithm: bbrl``), as the trainer uses them.

    ``policy.diagonal_cov`` selects BBRL std (diagonal covariance, diagonal projection) over
    BBRL cov (full covariance); ``train.set_variance`` the official covariance update.

    Example:
        >>> from torchrl_tce.trainers import load_config
        >>> bbrl = make_bbrl(load_config("configs/bbrl_cov_point_mass.yaml"))
        >>> type(bbrl.loss).__name__, bbrl.loss.set_variance
        ('BBRLLoss', True)
    """
    if env is None:
        env = make_env(cfg.env.name, **episodic_env_kwargs(cfg))
    info = task_info(env)
    prodmp = make_prodmp(cfg, info)
    policy_net = make_policy_net(cfg, info, prodmp)
    actor, policy = make_mp_actor(policy_net, prodmp, info.num_steps, context_key=CONTEXT_KEY)
    critic = TensorDictModule(make_critic_mlp(cfg, info.context_dim), in_keys=[CONTEXT_KEY],
                              out_keys=[CONTEXT_VALUE_KEY])
    projection = make_projection_of(cfg, prodmp.num_params, num_iterations(cfg, info))
    loss = BBRLLoss(actor, critic, projection, entropy_coef=cfg.train.entropy_coef,
                    normalize_advantage=cfg.advantage.normalize, set_variance=cfg.train.set_variance,
                    clip_epsilon=cfg.train.clip_epsilon)
    loss.make_value_estimator(gamma=cfg.advantage.gamma)
    device = torch.device(device if device is not None else cfg.device)
    dtype = DTYPES[cfg.train.dtype]
    loss.to(device=device, dtype=dtype)
    return BBRLComponents(info=info, prodmp=prodmp, policy_net=policy_net, actor=actor,
                          policy=policy, critic=critic, loss=loss, device=device, dtype=dtype)
