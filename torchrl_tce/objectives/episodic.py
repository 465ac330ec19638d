"""What the episodic losses (TCE, BBRL) share: a projected Gaussian actor, a critic, the stored
old policy and the keys forwarded to the value estimator."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_tce.objectives.projected import (
    ProjectedPolicy,
    check_clip_epsilon,
    check_coefficients,
    distribution_params,
    old_factor_like,
    project_policy,
    shared_rows,
    stored_policy,
)
from torchrl_tce.projections import BaseProjection


class ProjectedEpisodicLoss(LossModule):
    """Base of the episodic losses: an actor writing ``loc`` / ``scale_tril`` per episode,
    projected into the trust region of the policy stored with the episodes, and a critic.

    Subclasses define ``_AcceptedKeys`` (with ``loc`` and ``scale_tril``), ``_ESTIMATOR_KEYS``
    (the key names forwarded to the value estimator), ``make_value_estimator`` and the losses.

    Attributes:
        iteration: training iteration (int64 buffer) passed to the projection as ``step``.
    """

    _ESTIMATOR_KEYS: tuple[str, ...] = ()

    def __init__(
        self,
        actor_network: TensorDictModule,
        critic_network: TensorDictModule,
        projection: BaseProjection,
        *,
        entropy_coef: float,
        critic_coef: float,
        clip_epsilon: float | None,
        **coefficients: float,
    ) -> None:
        super().__init__()
        if not isinstance(projection, BaseProjection):
            raise TypeError(f"projection must be a BaseProjection, got {type(projection).__name__}")
        check_coefficients(entropy_coef=entropy_coef, critic_coef=critic_coef, **coefficients)
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.projection = projection
        self.entropy_coef = float(entropy_coef)
        self.critic_coef = float(critic_coef)
        self.clip_epsilon = check_clip_epsilon(clip_epsilon)
        self.register_buffer("iteration", torch.zeros((), dtype=torch.int64))
        critic_out = getattr(critic_network, "out_keys", None)
        if critic_out is not None and len(critic_out) == 1:
            self.set_keys(value=critic_out[0])

    @property
    def out_keys(self) -> list[NestedKey]:
        return ["loss_objective", "loss_trust_region", "loss_entropy", "loss_critic", "entropy",
                "ratio_mean", "ratio_max", "ratio_min", "log_ratio_abs"]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._estimator_keys())

    def _estimator_keys(self) -> dict[str, NestedKey]:
        return {name: getattr(self.tensor_keys, name) for name in self._ESTIMATOR_KEYS}

    def _old_policy(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The stored old policy; its factor ``[P, P]`` when every episode has the same one."""
        return stored_policy(tensordict, self.tensor_keys.loc, self.tensor_keys.scale_tril)

    def _project_current(self, actor_in: TensorDictBase, old_loc: torch.Tensor, old_scale: torch.Tensor,
                         step: int | None, mean_only: bool = False) -> ProjectedPolicy:
        """The current policy on ``actor_in`` projected around the stored old one (a shared
        factor, an expanded view over the episodes, is projected once)."""
        keys = self.tensor_keys
        loc, scale_tril = distribution_params(self.actor_network, actor_in, keys.loc, keys.scale_tril)
        shared = shared_rows(scale_tril, loc.ndim - 1)
        if shared is not None:
            scale_tril = shared
        old_scale = old_factor_like(old_loc, old_scale, shared is not None)
        step = int(self.iteration) if step is None else step
        return project_policy(self.projection, loc, scale_tril, old_loc, old_scale, step=step,
                              mean_only_trust_region=mean_only)

    def _actor_result(self, loss_objective: torch.Tensor, proj: ProjectedPolicy, ratio: torch.Tensor,
                      log_ratio: torch.Tensor, **extra: torch.Tensor) -> TensorDict:
        """The actor's losses (with their gradients) and detached diagnostics (``ratio`` /
        ``log_ratio`` of the scored terms)."""
        loss_entropy = -self.entropy_coef * proj.entropy.mean()
        with torch.no_grad():
            result = TensorDict(
                {
                    "loss_objective": loss_objective,
                    "loss_trust_region": proj.trust_region_loss,
                    "loss_entropy": loss_entropy,
                    "entropy": proj.entropy.detach().mean(),
                    "ratio_mean": ratio.mean(),
                    "ratio_max": ratio.max(),
                    "ratio_min": ratio.min(),
                    "log_ratio_abs": log_ratio.abs().mean(),
                    **extra,
                },
                batch_size=[],
            )
        for name, value in proj.diagnostics.items():
            result.set(name, value)
        return result
