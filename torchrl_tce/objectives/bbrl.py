"""The BBRL objective: one projected Gaussian over MP parameters per episode, scored on the
sampled parameters, with a critic of the context."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch.distributions import MultivariateNormal
from torchrl.objectives.utils import ValueEstimators, default_value_kwargs
from torchrl.objectives.value import GAE, TD0Estimator, TD1Estimator, TDLambdaEstimator

from torchrl_tce.layout import require
from torchrl_tce.objectives.episodic import ProjectedEpisodicLoss
from torchrl_tce.objectives.projected import ratio_gain
from torchrl_tce.projections import BaseProjection

_ESTIMATORS = {
    ValueEstimators.TD0: TD0Estimator,
    ValueEstimators.TD1: TD1Estimator,
    ValueEstimators.TDLambda: TDLambdaEstimator,
    ValueEstimators.GAE: GAE,
}


class BBRLActorInputs(NamedTuple):
    """What the BBRL policy loss reads from a batch, fixed while the policy changes
    (:meth:`BBRLLoss.actor_inputs`)."""

    actor_in: TensorDictBase
    params: torch.Tensor
    old_loc: torch.Tensor
    old_scale: torch.Tensor
    old_log_prob: torch.Tensor
    advantage: torch.Tensor

    def select(self, index: torch.Tensor) -> BBRLActorInputs:
        """The episodes ``index`` (a minibatch)."""
        shared = self.old_scale.ndim == 2
        return BBRLActorInputs(self.actor_in[index], self.params[index], self.old_loc[index],
                               self.old_scale if shared else self.old_scale[index],
                               self.old_log_prob[index], self.advantage[index])


def _log_prob(params: torch.Tensor, loc: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
    return MultivariateNormal(loc, scale_tril=scale_tril).log_prob(params)


class BBRLLoss(ProjectedEpisodicLoss):
    """Black-box episodic RL (BBRL): a trust-region projected Gaussian over the MP parameters,
    one decision per episode.

    Per episode the actor gives ``(mu, L) = pi(context)``; the projection maps it to
    ``(mu~, L~)`` inside the trust region around the old policy stored with the episode
    (``loc`` / ``scale_tril``). The objective is the importance-weighted likelihood of the
    sampled parameters ``w`` (``mp_params``) in parameter space, no ratio clipping:

    ``-mean_n[exp(log N(w_n; mu~_n, L~ L~^T) - log N(w_n; mu_old, L_old L_old^T)) A_n] - c_H H(pi~) + beta_TR * mean_n[d(pi, sg pi~)]``

    with ``A_n = R_n - V(context_n)``: the episode return minus a learned value of the context
    (normalised over the batch with ``normalize_advantage``). The episodic env ends the
    decision problem after one step, so the value estimator never bootstraps: by default
    TorchRL's :class:`~torchrl.objectives.value.TD0Estimator` with ``gamma=1`` and the
    ``done`` flag read as terminal. The critic loss is the MSE of ``V(context)`` against the
    returns.

    With ``set_variance`` (the official BBRL setting) the trust-region loss keeps only its mean
    part; the covariance is instead set to the projected one after each policy step:
    :meth:`projected_scale_tril` gives it for
    :meth:`~torchrl_tce.modules.policy.GaussianMPPolicyNet.set_shared_scale_tril`.

    Args:
        actor_network: the module reading the context and writing ``loc`` ``[N, P]`` and
            ``scale_tril`` ``[N, P, P]`` (a shared factor may be an expanded view), or the
            ``ProbabilisticActor`` built on it.
        critic_network: the context critic, writing ``state_value`` ``[N, 1]``.
        projection: trust-region projection; a diagonal one (``diagonal=True``) for "BBRL std"
            with a diagonal policy.
        entropy_coef: ``c_H``.
        critic_coef: factor of the critic loss in :meth:`forward`.
        normalize_advantage: standardise the advantages over the batch.
        set_variance: see above.
        clip_epsilon: PPO's clipped ratio instead of ``r A`` (an ablation; None = no clipping).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_tce.modules import ProDMP
        >>> from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
        >>> from torchrl_tce.projections import make_projection
        >>> mp = ProDMP(num_dof=2, num_basis=3, tau=1.0, dt=0.05)
        >>> actor, policy = make_mp_actor(GaussianMPPolicyNet(3, mp.num_params, hidden=[16]), mp, 20)
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"],
        ...                           out_keys=["state_value"])
        >>> loss = BBRLLoss(actor, critic, make_projection("kl", eps_mean=0.05, eps_cov=1e-3))
        >>> N = 6
        >>> td = TensorDict({"observation": torch.randn(N, 3), "init_time": torch.zeros(N, 1),
        ...     "init_pos": torch.zeros(N, 2), "init_vel": torch.zeros(N, 2),
        ...     ("next", "observation"): torch.randn(N, 3),
        ...     ("next", "reward"): torch.randn(N, 1),
        ...     ("next", "done"): torch.ones(N, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(N, 1, dtype=torch.bool)}, [N])
        >>> with torch.no_grad():
        ...     td = policy(td)  # samples the MP parameters, stores loc / scale_tril
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss_critic', 'loss_entropy', 'loss_objective', 'loss_trust_region']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys read by the loss; change them with ``set_keys``.

        ``value``, ``reward``, ``done``, ``terminated``, ``advantage`` and ``value_target`` are
        forwarded to the value estimator; ``terminated`` defaults to the ``done`` flag (the
        decision problem ends with every episode).
        """

        loc: NestedKey = "loc"
        scale_tril: NestedKey = "scale_tril"
        action: NestedKey = "mp_params"
        value: NestedKey = "state_value"
        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "done"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.TD0
    _ESTIMATOR_KEYS = ("value", "reward", "done", "terminated", "advantage", "value_target")

    def __init__(
        self,
        actor_network: TensorDictModule,
        critic_network: TensorDictModule,
        projection: BaseProjection,
        *,
        entropy_coef: float = 0.0,
        critic_coef: float = 1.0,
        normalize_advantage: bool = True,
        set_variance: bool = False,
        clip_epsilon: float | None = None,
    ) -> None:
        super().__init__(actor_network, critic_network, projection, entropy_coef=entropy_coef,
                         critic_coef=critic_coef, clip_epsilon=clip_epsilon)
        self.normalize_advantage = bool(normalize_advantage)
        self.set_variance = bool(set_variance)

    # ------------------------------------------------------------ keys
    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        found = [*self.actor_network.in_keys, keys.loc, keys.scale_tril, keys.action,
                 *self.value_estimator.in_keys]
        return list(dict.fromkeys(found))

    def make_value_estimator(self, value_type: ValueEstimators | None = None, **hyperparams) -> BBRLLoss:
        """A TorchRL value estimator on the context critic (default ``TD0`` with ``gamma=1``).

        Every TorchRL estimator gives ``R - V(context)`` here, since each episode is one
        terminal transition; ``hyperparams`` go to the estimator (``gamma``, ``lmbda``, ...).
        """
        if value_type is None:
            value_type = self.default_value_estimator
        if isinstance(value_type, str):
            value_type = next((v for v in ValueEstimators if v.name.lower() == value_type.lower()),
                              value_type)
        if value_type not in _ESTIMATORS:
            raise NotImplementedError(
                f"value estimator {value_type} is not available for BBRLLoss; use one of "
                f"{[v.name for v in _ESTIMATORS]}"
            )
        kwargs = {**default_value_kwargs(value_type), "gamma": 1.0, **hyperparams}
        if value_type is ValueEstimators.TD1:
            kwargs.pop("lmbda", None)
        self._value_estimator = _ESTIMATORS[value_type](value_network=self.critic_network, **kwargs)
        self.value_type = value_type
        self._value_estimator.set_keys(**self._estimator_keys())
        return self

    # ------------------------------------------------------------ pieces
    def advantage(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``R - V(context)`` ``[N, 1]`` from the value estimator (computed if missing),
        standardised over the batch with ``normalize_advantage``."""
        advantage = tensordict.get(self.tensor_keys.advantage, None)
        if advantage is None:
            with torch.no_grad():
                self.value_estimator(tensordict)
            advantage = tensordict.get(self.tensor_keys.advantage)
        if self.normalize_advantage and advantage.numel() > 1:
            advantage = (advantage - advantage.mean()) / advantage.std().clamp_min(1e-8)
        return advantage

    def actor_inputs(self, tensordict: TensorDictBase) -> BBRLActorInputs:
        """Everything :meth:`actor_loss` reads that the policy epochs do not change, once."""
        keys = self.tensor_keys
        actor_in = tensordict.select(*self.actor_network.in_keys, strict=False)
        for key in self.actor_network.in_keys:
            require(actor_in, key, "the episodic env (the actor's in_keys)")
        params = require(tensordict, keys.action, "the policy (the sampled MP parameters)")
        if not bool(torch.isfinite(params).all()):
            raise ValueError(f"{keys.action} holds non-finite MP parameters")
        old_loc, old_scale = self._old_policy(tensordict)
        with torch.no_grad():
            old_log_prob = _log_prob(params, old_loc, old_scale)
        advantage = self.advantage(tensordict).reshape(old_log_prob.shape)
        return BBRLActorInputs(actor_in, params, old_loc, old_scale, old_log_prob, advantage)

    def actor_loss(self, tensordict: TensorDictBase | BBRLActorInputs, step: int | None = None) -> TensorDict:
        """Objective, trust-region and entropy losses with diagnostics (``tensordict``: a
        batch or its :meth:`actor_inputs`)."""
        inputs = tensordict if isinstance(tensordict, BBRLActorInputs) else self.actor_inputs(tensordict)
        proj = self._project_current(inputs.actor_in, inputs.old_loc, inputs.old_scale, step,
                                     mean_only=self.set_variance)
        log_ratio = _log_prob(inputs.params, proj.loc, proj.scale_tril) - inputs.old_log_prob
        ratio = torch.exp(log_ratio)
        loss_objective = -ratio_gain(ratio, inputs.advantage, self.clip_epsilon).mean()
        return self._actor_result(loss_objective, proj, ratio, log_ratio)

    @torch.no_grad()
    def projected_scale_tril(self, tensordict: TensorDictBase | BBRLActorInputs,
                             step: int | None = None) -> torch.Tensor:
        """The shared factor ``[P, P]`` of the current policy projected around the old one
        (``set_variance``: what the covariance is set to after a policy step)."""
        inputs = tensordict if isinstance(tensordict, BBRLActorInputs) else self.actor_inputs(tensordict)
        proj = self._project_current(inputs.actor_in, inputs.old_loc, inputs.old_scale, step,
                                     mean_only=True)
        if proj.scale_tril.ndim != 2:
            raise ValueError("set_variance needs a shared (non-contextual) covariance")
        return proj.scale_tril

    def critic_loss(self, tensordict: TensorDictBase) -> TensorDict:
        """MSE of ``V(context)`` against the value targets (the returns)."""
        keys = self.tensor_keys
        if tensordict.get(keys.value_target, None) is None:
            with torch.no_grad():
                self.value_estimator(tensordict)
        target = tensordict.get(keys.value_target)
        value = self.critic_network(tensordict.select(*self.critic_network.in_keys).copy()).get(keys.value)
        return self.critic_loss_from_values(value, target)

    def critic_loss_from_values(self, value: torch.Tensor, target: torch.Tensor) -> TensorDict:
        loss = ((value - target) ** 2).mean()
        return TensorDict({"loss_critic": self.critic_coef * loss}, batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = tensordict.clone(False)
        if tensordict.get(self.tensor_keys.advantage, None) is None:
            with torch.no_grad():
                self.value_estimator(tensordict)
        out = self.actor_loss(tensordict)
        out.update(self.critic_loss(tensordict))
        return out
