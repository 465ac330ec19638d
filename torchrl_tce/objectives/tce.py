"""The TCE objective: projected, importance-weighted segment likelihoods plus a step critic."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_tce.modules.prodmp import ProDMP
from torchrl_tce.modules.prodmp.tensordict_module import batch_scalar
from torchrl_tce.projections import BaseProjection, gaussian_entropy
from torchrl_tce.value import SegmentAdvantage


def _shared_rows(value: torch.Tensor, batch_ndim: int) -> torch.Tensor | None:
    """The common row if ``value`` is an expanded (stride-0) copy over its batch dims."""
    if batch_ndim and all(stride == 0 for stride in value.stride()[:batch_ndim]):
        return value[(0,) * batch_ndim]
    return None


def _all_rows_equal(value: torch.Tensor) -> bool:
    flat = value.reshape(value.shape[0], -1)
    return bool((flat == flat[:1]).all())


class TCELoss(LossModule):
    """TCE loss: trust-region projected policy scored on trajectory segments, and its critic.

    Per episode ``n`` the policy gives ``(mu, L) = pi(context)``; the projection layer maps it to
    ``(mu~, L~)`` inside the trust region around the old ``(mu_old, L_old)`` stored with the
    episode; each segment's log-likelihood is the joint Gaussian of the desired positions at its
    two boundary times (:meth:`ProDMP.segment_distribution`). The objective is

    ``-mean_{n,j}[exp(logp~_nj - logp_old_nj) A_nj] - c_H H(pi~) + beta_TR * mean_n[d(pi, sg pi~)]``

    (no ratio clipping), and the critic loss is the masked MSE of the step values against the
    GAE targets written by the value estimator (:class:`~torchrl_tce.value.SegmentAdvantage`).

    Args:
        actor_network: module reading the context and writing ``loc`` ``[N, P]`` and
            ``scale_tril`` ``[N, P, P]`` (an expanded shared factor is detected and used once).
        critic_network: step-level critic (see :class:`SegmentAdvantage`).
        prodmp: the movement primitive of the policy.
        projection: trust-region projection (``make_projection("kl", ...)``; ``"none"`` for the
            unprojected ablation).
        entropy_coef: ``c_H``.
        critic_coef: factor of the critic loss in :meth:`forward`.
        segment_reg: relative regularisation of the segment covariances.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl_tce.modules import ProDMP
        >>> from torchrl_tce.modules.policy import GaussianMPPolicyNet
        >>> from torchrl_tce.projections import make_projection
        >>> mp = ProDMP(num_dof=2, num_basis=3, tau=1.0, dt=0.05)
        >>> actor = TensorDictModule(GaussianMPPolicyNet(3, mp.num_params, hidden=[16]),
        ...                          in_keys=["observation"], out_keys=["loc", "scale_tril"])
        >>> critic = TensorDictModule(torch.nn.Linear(4, 1), in_keys=["step_obs"], out_keys=["state_value"])
        >>> loss = TCELoss(actor, critic, mp, make_projection("kl", eps_mean=0.05, eps_cov=5e-4))
        >>> N, K = 6, 4
        >>> td = TensorDict({"observation": torch.randn(N, 3), "init_time": torch.zeros(N),
        ...     "init_pos": torch.zeros(N, 2), "init_vel": torch.zeros(N, 2),
        ...     "segment_times": torch.linspace(0.05, 1.0, K + 1).unfold(0, 2, 1).expand(N, K, 2),
        ...     "segment_pos": torch.randn(N, K, 2, 2), "segment_advantage": torch.randn(N, K),
        ...     ("next", "step_obs"): torch.randn(N, 21, 4),
        ...     ("next", "step", "value_target"): torch.randn(N, 20, 1),
        ...     ("next", "step", "valid"): torch.ones(N, 20, dtype=torch.bool)}, [N])
        >>> with torch.no_grad():
        ...     _ = td.update(actor(td.select("observation")))
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss_critic', 'loss_entropy', 'loss_objective', 'loss_trust_region']
    """

    @dataclass
    class _AcceptedKeys:
        """Tensordict keys read by the loss; change them with ``set_keys``."""

        observation: NestedKey = "observation"
        loc: NestedKey = "loc"
        scale_tril: NestedKey = "scale_tril"
        init_time: NestedKey = "init_time"
        init_pos: NestedKey = "init_pos"
        init_vel: NestedKey = "init_vel"
        segment_times: NestedKey = "segment_times"
        segment_pos: NestedKey = "segment_pos"
        segment_advantage: NestedKey = "segment_advantage"
        old_segment_log_prob: NestedKey = "old_segment_log_prob"
        step_obs: NestedKey = ("next", "step_obs")
        value_target: NestedKey = ("next", "step", "value_target")
        valid: NestedKey = ("next", "step", "valid")
        value: NestedKey = "state_value"
        # keys of the value estimator (forwarded by make_value_estimator)
        reward: NestedKey = ("next", "step", "reward")
        done: NestedKey = ("next", "step", "done")
        terminated: NestedKey = ("next", "step", "terminated")
        advantage: NestedKey = ("next", "step", "advantage")
        segment_index: NestedKey = "segment_index"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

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
    ) -> None:
        super().__init__()
        if not isinstance(projection, BaseProjection):
            raise TypeError(f"projection must be a BaseProjection, got {type(projection).__name__}")
        for name, value in (("entropy_coef", entropy_coef), ("critic_coef", critic_coef),
                            ("segment_reg", segment_reg)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite float >= 0, got {value}")
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.prodmp = prodmp
        self.projection = projection
        self.entropy_coef = float(entropy_coef)
        self.critic_coef = float(critic_coef)
        self.segment_reg = float(segment_reg)

    # ------------------------------------------------------------ value estimator
    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._estimator_keys())

    def _estimator_keys(self) -> dict[str, NestedKey]:
        keys = self.tensor_keys
        return dict(step_obs=keys.step_obs, reward=keys.reward, done=keys.done,
                    terminated=keys.terminated, valid=keys.valid, advantage=keys.advantage,
                    value_target=keys.value_target, value=keys.value,
                    segment_index=keys.segment_index, segment_advantage=keys.segment_advantage)

    def make_value_estimator(self, value_type=None, **hyperparams) -> TCELoss:
        """Builds the :class:`SegmentAdvantage` estimator on this loss's critic.

        ``hyperparams`` go to :class:`SegmentAdvantage` (``gamma``, ``lmbda``, ``mode``,
        ``normalize``, ``bootstrap_truncated``). ``value_type`` must be None or
        ``SegmentAdvantage``.
        """
        if value_type not in (None, SegmentAdvantage):
            raise ValueError(f"TCELoss supports the SegmentAdvantage estimator only, got {value_type}")
        self._value_estimator = SegmentAdvantage(value_network=self.critic_network, **hyperparams)
        self._value_estimator.set_keys(**self._estimator_keys())
        return self

    def _default_value_estimator(self) -> None:
        self.make_value_estimator()

    # ------------------------------------------------------------ pieces
    def _segment_inputs(self, tensordict: TensorDictBase):
        keys = self.tensor_keys
        times = tensordict.get(keys.segment_times)
        init_time = tensordict.get(keys.init_time)
        init_time = batch_scalar(init_time, times.shape[:-2])
        # Same segment times and start time for the whole batch: the segment covariances then
        # depend on the episode only through L and are computed once for a shared L.
        if times.ndim == 3 and _all_rows_equal(times) and _all_rows_equal(init_time[:, None]):
            times, init_time = times[0], init_time[0]
        return times, init_time, tensordict.get(keys.init_pos), tensordict.get(keys.init_vel)

    def segment_log_prob(self, tensordict: TensorDictBase, loc: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
        """Log-likelihood ``[N, K]`` of the episodes' segment positions under ``N(loc, L L^T)``."""
        times, init_time, init_pos, init_vel = self._segment_inputs(tensordict)
        dist = self.prodmp.segment_distribution(times, loc, scale_tril, init_time, init_pos,
                                                init_vel, reg=self.segment_reg)
        values = ProDMP.flatten_dof_major(tensordict.get(self.tensor_keys.segment_pos))
        return dist.log_prob(values)

    def _old_policy(self, tensordict: TensorDictBase, shared: bool):
        loc = tensordict.get(self.tensor_keys.loc)
        scale_tril = tensordict.get(self.tensor_keys.scale_tril)
        if shared:
            if not _all_rows_equal(scale_tril):
                raise ValueError(
                    "the policy's covariance is shared but the stored old scale_tril differs across "
                    "episodes: the batch mixes data of several policy versions"
                )
            scale_tril = scale_tril[0]
        return loc, scale_tril

    def old_segment_log_prob(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Segment log-likelihoods under the stored old policy (cached in the tensordict)."""
        key = self.tensor_keys.old_segment_log_prob
        cached = tensordict.get(key, None)
        if cached is not None:
            return cached
        with torch.no_grad():
            scale = tensordict.get(self.tensor_keys.scale_tril)
            shared = _all_rows_equal(scale)
            loc, scale = self._old_policy(tensordict, shared)
            value = self.segment_log_prob(tensordict, loc, scale)
        tensordict.set(key, value)
        return value

    def actor_loss(self, tensordict: TensorDictBase, step: int | None = None) -> TensorDict:
        """Objective, trust-region and entropy losses with diagnostics."""
        keys = self.tensor_keys
        out = self.actor_network(tensordict.select(keys.observation).copy())
        loc, scale_tril = out.get("loc"), out.get("scale_tril")
        shared_scale = _shared_rows(scale_tril, loc.ndim - 1)
        if shared_scale is not None:
            scale_tril = shared_scale
        old_loc, old_scale = self._old_policy(tensordict, shared_scale is not None)
        old_logp = self.old_segment_log_prob(tensordict)
        proj = self.projection(loc, scale_tril, old_loc, old_scale, step=step)
        logp = self.segment_log_prob(tensordict, proj.loc, proj.scale_tril)
        advantage = tensordict.get(keys.segment_advantage)
        if advantage.shape != logp.shape:
            raise ValueError(
                f"{keys.segment_advantage} has shape {tuple(advantage.shape)} but the segments give "
                f"{tuple(logp.shape)}"
            )
        log_ratio = logp - old_logp
        ratio = torch.exp(log_ratio)
        loss_objective = -(ratio * advantage).mean()
        loss_trust_region = self.projection.trust_region_loss(loc, scale_tril, proj.loc, proj.scale_tril)
        entropy = gaussian_entropy(proj.scale_tril)
        result = TensorDict(
            {
                "loss_objective": loss_objective,
                "loss_trust_region": loss_trust_region,
                "loss_entropy": -self.entropy_coef * entropy.mean(),
                "entropy": entropy.detach().mean(),
                "ratio_mean": ratio.detach().mean(),
                "ratio_max": ratio.detach().max(),
                "ratio_min": ratio.detach().min(),
                "log_ratio_abs": log_ratio.detach().abs().mean(),
            },
            batch_size=[],
        )
        for name, value in proj.diagnostics.items():
            result.set(name, value)
        return result

    def critic_loss(self, tensordict: TensorDictBase) -> TensorDict:
        """Masked MSE of the step values against the value targets."""
        keys = self.tensor_keys
        targets = tensordict.get(keys.value_target)
        valid = tensordict.get(keys.valid).to(targets.dtype)
        values = self.value_estimator.step_values(tensordict)[..., :-1, :]
        err = (values - targets).squeeze(-1) ** 2
        loss = (err * valid).sum() / valid.sum().clamp_min(1.0)
        return TensorDict({"loss_critic": self.critic_coef * loss}, batch_size=[])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.actor_loss(tensordict)
        out.update(self.critic_loss(tensordict))
        return out
