"""The TCE objective: projected, importance-weighted segment likelihoods plus a step critic."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import ValueEstimatorBase

from torchrl_tce.layout import batch_scalar, require
from torchrl_tce.modules.prodmp import REG_SCOPES, ProDMP, SegmentBasis
from torchrl_tce.objectives.episodic import ProjectedEpisodicLoss
from torchrl_tce.objectives.projected import (
    all_rows_equal,
    ratio_gain,
)
from torchrl_tce.projections import BaseProjection
from torchrl_tce.value import SegmentAdvantage

# TorchRL's estimator types map onto the lambda of the step critic targets of SegmentAdvantage
# (TD(0) = GAE with lambda 0, TD(1) = lambda 1); None: the lambda given (default 0.95).
_ESTIMATOR_LAMBDA = {
    ValueEstimators.TD0: 0.0,
    ValueEstimators.TD1: 1.0,
    ValueEstimators.TDLambda: None,
    ValueEstimators.GAE: None,
}


class ActorInputs(NamedTuple):
    """What the policy loss reads from a batch, fixed while the policy changes
    (:meth:`TCELoss.actor_inputs`): the actor's inputs, the stored old policy (its factor
    ``[P, P]`` when the batch shares it), the old segment log-likelihoods, the segment
    advantages and validity ``[N, K]``, the segments' basis and boundary positions."""

    actor_in: TensorDictBase
    old_loc: torch.Tensor
    old_scale: torch.Tensor
    old_log_prob: torch.Tensor
    advantage: torch.Tensor
    valid: torch.Tensor
    segments: SegmentBasis
    positions: torch.Tensor

    def select(self, index: torch.Tensor) -> ActorInputs:
        """The episodes ``index`` (a minibatch)."""
        shared = self.old_scale.ndim == 2
        return ActorInputs(
            self.actor_in[index], self.old_loc[index],
            self.old_scale if shared else self.old_scale[index], self.old_log_prob[index],
            self.advantage[index], self.valid[index], self.segments.select(index),
            self.positions[index],
        )


class TCELoss(ProjectedEpisodicLoss):
    """TCE loss: trust-region projected policy scored on trajectory segments, and its critic.

    Per episode ``n`` the actor gives ``(mu, L) = pi(context)``; the projection layer maps it to
    ``(mu~, L~)`` inside the trust region around the old ``(mu_old, L_old)`` stored with the
    episode (``loc`` / ``scale_tril``, written by the policy at collection). Each segment's
    log-likelihood is the joint Gaussian of the desired positions at its two boundary times
    (:meth:`ProDMP.segment_distribution`); the positions are read from the episode's desired
    trajectory (``("action", "pos")``) at the segment's boundary indices, whose times are
    ``init_time + (index + 1) dt``. The objective is

    ``-mean_{n,j valid}[exp(logp~_nj - logp_old_nj) A_nj] - c_H H(pi~) + beta_TR * mean_n[d(pi, sg pi~)]``

    (no ratio clipping unless ``clip_epsilon`` is given: the paper's ablation replaces the
    projection by PPO's clipped ratio, ``projection=make_projection("none")``; segments after the end of an episode are left out, see
    :class:`~torchrl_tce.value.SegmentAdvantage`), and the critic loss is the masked MSE of the
    step values against the value targets.

    Like TorchRL's own losses, ``loss(td)`` computes what it needs on a shallow clone of ``td``:
    the value estimator runs when the segment advantages or the value targets are missing, and
    the old segment log-likelihoods are computed from the stored old policy unless
    :meth:`old_segment_log_prob` cached them in the segment container (which a new draw of the
    segments replaces). The segments themselves come from
    :class:`~torchrl_tce.transforms.SegmentSampler`.

    Args:
        actor_network: the module reading the context (its ``in_keys``) and writing ``loc``
            ``[N, P]`` and ``scale_tril`` ``[N, P, P]`` (an expanded shared factor is detected
            and used once), or the ``ProbabilisticActor`` built on it (its distribution
            parameters are used, nothing is sampled).
        critic_network: step-level critic (see :class:`SegmentAdvantage`).
        prodmp: the movement primitive of the policy.
        projection: trust-region projection (``make_projection("kl", ...)``; ``"none"`` for the
            unprojected ablation). Its entropy schedule, if any, is evaluated at
            :attr:`iteration`.
        entropy_coef: ``c_H``.
        critic_coef: factor of the critic loss in :meth:`forward`.
        segment_reg: relative regularisation of the segment covariances: ``segment_reg``
            times the largest variance is added to their diagonal.
        segment_reg_scope: where that largest variance is taken: ``"each"`` (default, every
            segment its own) or ``"batch"`` (one over all episodes, segments and DoFs of the
            batch passed to the loss, as the original implementation does).
        clip_epsilon: if given, the objective is PPO's clipped surrogate
            ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` per segment instead of ``r A``.

    A diagonal projection (``make_projection(..., diagonal=True)``) goes with a diagonal
    policy (``GaussianMPPolicyNet(..., diagonal_cov=True)``, "TCE std"): the projection then
    acts on the standard deviations and the covariance stays exactly diagonal.

    Attributes:
        iteration: training iteration (int64 buffer) passed to the projection as ``step``;
            increment it once per training iteration (``loss.iteration += 1``) when an entropy
            schedule is used.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_tce.modules import ProDMP
        >>> from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
        >>> from torchrl_tce.projections import make_projection
        >>> from torchrl_tce.transforms import SegmentSampler
        >>> mp = ProDMP(num_dof=2, num_basis=3, tau=1.0, dt=0.05)
        >>> actor, policy = make_mp_actor(GaussianMPPolicyNet(3, mp.num_params, hidden=[16]), mp, 20)
        >>> critic = TensorDictModule(torch.nn.Linear(4, 1), in_keys=[("next", "step_obs")],
        ...                           out_keys=[("next", "step_value")])
        >>> loss = TCELoss(actor, critic, mp, make_projection("kl", eps_mean=0.05, eps_cov=5e-4))
        >>> N, T = 6, 20
        >>> td = TensorDict({"observation": torch.randn(N, 3), "init_time": torch.zeros(N, 1),
        ...     "init_pos": torch.zeros(N, 2), "init_vel": torch.zeros(N, 2),
        ...     ("next", "step_obs"): torch.randn(N, T + 1, 4),
        ...     ("next", "step", "reward"): torch.randn(N, T, 1),
        ...     ("next", "step", "done"): torch.zeros(N, T, 1, dtype=torch.bool),
        ...     ("next", "step", "terminated"): torch.zeros(N, T, 1, dtype=torch.bool),
        ...     ("next", "step", "valid"): torch.ones(N, T, dtype=torch.bool)}, [N])
        >>> with torch.no_grad():
        ...     td = policy(td)  # samples a trajectory per episode, stores loc / scale_tril
        >>> td = SegmentSampler(num_steps=T, num_boundaries=5, seed=0)(td)
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss_critic', 'loss_entropy', 'loss_objective', 'loss_trust_region']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys read by the loss; change them with ``set_keys``.

        The estimator's keys (``value``, ``reward``, ``done``, ``terminated``, ``valid``,
        ``advantage``, ``value_target``, ``segment_index``, ``segment_advantage``,
        ``segment_valid``) are forwarded to it.
        """

        loc: NestedKey = "loc"
        scale_tril: NestedKey = "scale_tril"
        action: NestedKey = ("action", "pos")
        init_time: NestedKey = "init_time"
        init_pos: NestedKey = "init_pos"
        init_vel: NestedKey = "init_vel"
        segment_index: NestedKey = ("segments", "index")
        segment_advantage: NestedKey = ("segments", "advantage")
        segment_valid: NestedKey = ("segments", "valid")
        old_segment_log_prob: NestedKey = ("segments", "old_log_prob")
        value: NestedKey = ("next", "step_value")
        value_target: NestedKey = ("next", "step", "value_target")
        valid: NestedKey = ("next", "step", "valid")
        reward: NestedKey = ("next", "step", "reward")
        done: NestedKey = ("next", "step", "done")
        terminated: NestedKey = ("next", "step", "terminated")
        advantage: NestedKey = ("next", "step", "advantage")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE
    _ESTIMATOR_KEYS = ("value", "reward", "done", "terminated", "valid", "advantage",
                       "value_target", "segment_index", "segment_advantage", "segment_valid")

    def __init__(
        self,
        actor_network: TensorDictModule,
        critic_network: TensorDictModule,
        prodmp: ProDMP,
        projection: BaseProjection,
        *,
        entropy_coef: float = 0.0,
        critic_coef: float = 1.0,
        segment_reg: float = 1e-4,
        segment_reg_scope: str = "each",
        clip_epsilon: float | None = None,
    ) -> None:
        if not isinstance(prodmp, ProDMP):
            raise TypeError(f"prodmp must be a ProDMP, got {type(prodmp).__name__}")
        if segment_reg_scope not in REG_SCOPES:
            raise ValueError(f"segment_reg_scope must be one of {REG_SCOPES}, got {segment_reg_scope!r}")
        super().__init__(actor_network, critic_network, projection, entropy_coef=entropy_coef,
                         critic_coef=critic_coef, clip_epsilon=clip_epsilon, segment_reg=segment_reg)
        self.prodmp = prodmp
        self.segment_reg = float(segment_reg)
        self.segment_reg_scope = segment_reg_scope

    # ------------------------------------------------------------ keys
    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        found = [*self.actor_network.in_keys, keys.loc, keys.scale_tril, keys.action,
                 keys.init_time, keys.init_pos, keys.init_vel, *self.value_estimator.in_keys]
        return list(dict.fromkeys(found))

    # ------------------------------------------------------------ value estimator
    def make_value_estimator(self, value_type=None, **hyperparams) -> TCELoss:
        """Builds the :class:`SegmentAdvantage` estimator on this loss's critic.

        Args:
            value_type: ``None`` (the default, :attr:`default_value_estimator`), a
                :class:`~torchrl.objectives.utils.ValueEstimators` member or its string alias:
                ``GAE`` / ``TDLambda`` (critic targets with the given ``lmbda``), ``TD0``
                (``lmbda=0``) or ``TD1`` (``lmbda=1``); a :class:`SegmentAdvantage` instance
                (used as it is, with this loss's keys) or subclass (built with
                ``hyperparams``).
            **hyperparams: :class:`SegmentAdvantage` arguments (``gamma``, ``lmbda``, ``mode``,
                ``normalize``, ``bootstrap_truncated``, ``device``).
        """
        if value_type is None:
            value_type = self.default_value_estimator
        if isinstance(value_type, SegmentAdvantage):
            estimator = value_type
        elif isinstance(value_type, type) and issubclass(value_type, SegmentAdvantage):
            estimator = value_type(value_network=self.critic_network, **hyperparams)
        elif isinstance(value_type, ValueEstimatorBase) or isinstance(value_type, type):
            name = value_type.__name__ if isinstance(value_type, type) else type(value_type).__name__
            raise TypeError(
                f"TCELoss needs per-segment advantages from a SegmentAdvantage estimator, got {name}"
            )
        else:
            if isinstance(value_type, str):
                value_type = next((v for v in ValueEstimators if v.name.lower() == value_type.lower()),
                                  value_type)
            if value_type not in _ESTIMATOR_LAMBDA:
                raise NotImplementedError(
                    f"value estimator {value_type} is not available for TCELoss; use one of "
                    f"{[v.name for v in _ESTIMATOR_LAMBDA]} or a SegmentAdvantage"
                )
            fixed = _ESTIMATOR_LAMBDA[value_type]
            if fixed is not None:
                if hyperparams.get("lmbda", fixed) != fixed:
                    raise ValueError(f"{value_type.name} fixes lmbda={fixed}, got {hyperparams['lmbda']}")
                hyperparams["lmbda"] = fixed
            estimator = SegmentAdvantage(value_network=self.critic_network, **hyperparams)
        self._value_estimator = estimator
        self.value_type = value_type if not isinstance(value_type, SegmentAdvantage) else type(value_type)
        estimator.set_keys(**self._estimator_keys())
        return self

    # ------------------------------------------------------------ pieces
    def _segment_terms(self, tensordict: TensorDictBase) -> tuple[SegmentBasis, torch.Tensor]:
        """The segments' :class:`SegmentBasis` (shared when the batch shares the segment times)
        and the boundary positions ``[N, K, 2 D]`` (DoF-major)."""
        keys = self.tensor_keys
        index = require(tensordict, keys.segment_index, "SegmentSampler")
        pos = require(tensordict, keys.action, "the policy (the desired trajectory)")
        init_time = require(tensordict, keys.init_time, "the episodic env")
        init_pos = require(tensordict, keys.init_pos, "the episodic env")
        init_vel = require(tensordict, keys.init_vel, "the episodic env")
        batch = index.shape[:-2]
        if pos.shape[:-2] != batch or int(index.max()) >= pos.shape[-2] or int(index.min()) < 0:
            raise ValueError(
                f"{keys.segment_index} {tuple(index.shape)} does not index the trajectory "
                f"{keys.action} {tuple(pos.shape)}"
            )
        init_time = batch_scalar(init_time, batch)
        positions = torch.take_along_dim(pos, index.flatten(-2)[..., None], dim=-2)
        positions = positions.unflatten(-2, index.shape[-2:])
        if not bool(torch.isfinite(positions).all()):
            raise ValueError(f"{keys.action} holds non-finite positions at segment boundaries")
        times = init_time[..., None, None] + (index + 1).to(init_time.dtype) * self.prodmp.dt
        # Same segment times for the whole batch: the segment covariances then depend on the
        # episode only through L and are computed once for a shared L.
        if index.ndim == 3 and all_rows_equal(index) and all_rows_equal(init_time[:, None]):
            times, init_time = times[0], init_time[0]
        basis = self.prodmp.segment_basis(times, init_time, init_pos, init_vel)
        return basis, ProDMP.flatten_dof_major(positions)

    def _log_prob(self, basis: SegmentBasis, positions: torch.Tensor, loc: torch.Tensor,
                  scale_tril: torch.Tensor) -> torch.Tensor:
        dist = self.prodmp.segment_distribution_from(basis, loc, scale_tril, reg=self.segment_reg,
                                                     reg_scope=self.segment_reg_scope)
        return dist.log_prob(positions)

    def segment_log_prob(self, tensordict: TensorDictBase, loc: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
        """Log-likelihood ``[N, K]`` of the episodes' segment positions under ``N(loc, L L^T)``."""
        return self._log_prob(*self._segment_terms(tensordict), loc, scale_tril)

    @torch.no_grad()
    def _old_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        return self.segment_log_prob(tensordict, *self._old_policy(tensordict))

    def old_segment_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Segment log-likelihoods ``[N, K]`` under the stored old policy, cached in ``tensordict``.

        The value is written inside the segment container (``("segments", "old_log_prob")``),
        so it disappears when the segments are drawn anew. Calling this once per iteration saves
        recomputing it in every epoch.
        """
        key = self.tensor_keys.old_segment_log_prob
        cached = tensordict.get(key, None)
        if cached is None:
            cached = self._old_log_prob(tensordict)
            tensordict.set(key, cached)
        return cached

    def actor_inputs(self, tensordict: TensorDictBase) -> ActorInputs:
        """Everything :meth:`actor_loss` reads from ``tensordict`` that does not depend on the
        current policy, checked and precomputed once (the policy epochs of an iteration reuse
        it; :meth:`ActorInputs.select` takes minibatches)."""
        keys = self.tensor_keys
        actor_in = tensordict.select(*self.actor_network.in_keys, strict=False)
        for key in self.actor_network.in_keys:
            require(actor_in, key, "the episodic env (the actor's in_keys)")
        basis, positions = self._segment_terms(tensordict)
        old_loc, old_scale = self._old_policy(tensordict)
        old_logp = tensordict.get(keys.old_segment_log_prob, None)
        if old_logp is None:
            with torch.no_grad():
                old_logp = self._log_prob(basis, positions, old_loc, old_scale)
        advantage = require(tensordict, keys.segment_advantage, "the value estimator")
        valid = require(tensordict, keys.segment_valid, "the value estimator").to(torch.bool)
        if advantage.shape != old_logp.shape or valid.shape != old_logp.shape:
            raise ValueError(
                f"{keys.segment_advantage} {tuple(advantage.shape)} and {keys.segment_valid} "
                f"{tuple(valid.shape)} must match the segments {tuple(old_logp.shape)}"
            )
        return ActorInputs(actor_in, old_loc, old_scale, old_logp, advantage, valid, basis, positions)

    def actor_loss(self, tensordict: TensorDictBase | ActorInputs, step: int | None = None) -> TensorDict:
        """Objective, trust-region and entropy losses with diagnostics.

        ``tensordict``: a batch, or its :meth:`actor_inputs`. ``step`` (default
        :attr:`iteration`) is passed to the projection's entropy schedule.
        """
        inputs = tensordict if isinstance(tensordict, ActorInputs) else self.actor_inputs(tensordict)
        proj = self._project_current(inputs.actor_in, inputs.old_loc, inputs.old_scale, step)
        logp = self._log_prob(inputs.segments, inputs.positions, proj.loc, proj.scale_tril)
        valid = inputs.valid
        log_ratio = logp - inputs.old_log_prob
        ratio = torch.exp(log_ratio)
        gain = torch.where(valid, ratio_gain(ratio, inputs.advantage, self.clip_epsilon),
                           torch.zeros_like(ratio))
        loss_objective = -gain.sum() / valid.sum().clamp_min(1)
        return self._actor_result(loss_objective, proj, ratio[valid], log_ratio[valid],
                                  segments_valid=valid.to(ratio.dtype).mean())

    def critic_loss(self, tensordict: TensorDictBase) -> TensorDict:
        """Masked MSE of the step values against the value targets."""
        keys = self.tensor_keys
        targets = require(tensordict, keys.value_target, "the value estimator")
        valid = require(tensordict, keys.valid, "the episodic env")
        values = self.value_estimator.step_values(tensordict)[..., :-1, :]
        return self.critic_loss_from_values(values, targets, valid)

    def critic_loss_from_values(self, values: torch.Tensor, targets: torch.Tensor,
                                valid: torch.Tensor) -> TensorDict:
        """:meth:`critic_loss` from the step values ``[*, T, 1]`` of the states before each step."""
        valid = valid.to(targets.dtype)
        err = (values - targets).squeeze(-1) ** 2
        loss = (err * valid).sum() / valid.sum().clamp_min(1.0)
        return TensorDict({"loss_critic": self.critic_coef * loss}, batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        tensordict = tensordict.clone(False)
        require(tensordict, keys.segment_index, "SegmentSampler")
        needed = (keys.segment_advantage, keys.segment_valid, keys.value_target)
        if any(tensordict.get(key, None) is None for key in needed):
            with torch.no_grad():
                self.value_estimator(tensordict)
        out = self.actor_loss(tensordict)
        out.update(self.critic_loss(tensordict))
        return out
