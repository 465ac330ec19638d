"""Episodic Gaussian policy over movement-primitive parameters.

context -> MLP -> ``loc`` [P] and ``scale_tril`` [P, P] (full covariance), sampled by a
:class:`~torchrl.modules.ProbabilisticActor` with a MultivariateNormal, then turned into the
desired trajectory (the action) by a :class:`~torchrl_tce.modules.ProDMPModule`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torch.distributions import MultivariateNormal
from torch.nn import functional as F  # noqa: N812
from torchrl.modules import MLP, ProbabilisticActor

from torchrl_tce.layout import TIMING_VIOLATION_KEY
from torchrl_tce.modules.init import HIDDEN_GAIN, orthogonal_init_
from torchrl_tce.modules.prodmp import ProDMP, ProDMPModule

MEAN_HEAD_GAIN = 0.01


def _inverse_softplus(value: float) -> float:
    return value + math.log(-math.expm1(-value))


class CholeskyHead(nn.Module):
    """Maps raw values to a Cholesky factor: softplus diagonal + ``min_std``, free lower part
    (no lower part with ``diagonal``: the factor is ``diag(std)``)."""

    def __init__(self, dim: int, min_std: float, init_std: float, diagonal: bool = False) -> None:
        super().__init__()
        self.diagonal = bool(diagonal)
        if not min_std >= 0:
            raise ValueError(f"min_std must be >= 0, got {min_std}")
        if not init_std > min_std:
            raise ValueError(f"init_std must be > min_std, got init_std={init_std}, min_std={min_std}")
        self.dim = dim
        self.min_std = float(min_std)
        self.diag_bias = _inverse_softplus(init_std - min_std)
        rows, cols = torch.tril_indices(dim, dim, offset=-1)
        self.register_buffer("rows", rows, persistent=False)
        self.register_buffer("cols", cols, persistent=False)

    @property
    def num_raw(self) -> int:
        return self.dim if self.diagonal else self.dim * (self.dim + 1) // 2

    def forward(self, raw: torch.Tensor) -> torch.Tensor:
        diag_raw, off = raw[..., : self.dim], raw[..., self.dim :]
        diag = torch.diag_embed(F.softplus(diag_raw + self.diag_bias) + self.min_std)
        if self.diagonal:
            return diag
        scale = raw.new_zeros(*raw.shape[:-1], self.dim, self.dim)
        scale[..., self.rows, self.cols] = off
        return scale + diag

    def inverse(self, scale_tril: torch.Tensor) -> torch.Tensor:
        """The raw values whose factor is ``scale_tril`` (diagonal entries must exceed
        ``min_std``; the upper triangle is ignored)."""
        diag = scale_tril.diagonal(dim1=-2, dim2=-1) - self.min_std
        if not bool((diag > 0).all()):
            raise ValueError(f"the factor's diagonal must exceed min_std={self.min_std}")
        diag_raw = diag + torch.log(-torch.expm1(-diag)) - self.diag_bias  # inverse softplus
        if self.diagonal:
            return diag_raw
        return torch.cat([diag_raw, scale_tril[..., self.rows, self.cols]], dim=-1)


class GaussianMPPolicyNet(nn.Module):
    """Context -> (loc, scale_tril) of a full-covariance Gaussian over ProDMP parameters.

    Args:
        context_dim: size of the context observation.
        num_params: number of MP parameters ``P``.
        hidden: hidden layer sizes of the mean network.
        activation: activation class of the MLPs.
        contextual_cov: if True, the Cholesky factor is an output of the network (from the
            last hidden layer); otherwise one learned, non-contextual factor shared by all
            contexts (the TCE default), returned expanded to the batch without a copy.
        diagonal_cov: a diagonal covariance (one std per parameter; "TCE std", "BBRL std")
            instead of a full one.
        init_std: initial standard deviation of every parameter.
        min_std: lower bound of the diagonal of the Cholesky factor.
        init: ``"default"`` (PyTorch's Linear init for the hidden layers, the mean head
            ``U(-1e-3, 1e-3)``) or ``"orthogonal"`` (gain ``sqrt(2)`` on the hidden layers,
            ``0.01`` on the mean head, zero biases); the mean head's bias starts at zero in both,
            the covariance at ``init_std``.

    Example:
        >>> net = GaussianMPPolicyNet(context_dim=7, num_params=63)
        >>> loc, scale_tril = net(torch.zeros(5, 7))
        >>> loc.shape, scale_tril.shape
        (torch.Size([5, 63]), torch.Size([5, 63, 63]))
    """

    def __init__(
        self,
        context_dim: int,
        num_params: int,
        hidden: Sequence[int] = (128, 128),
        activation: type[nn.Module] = nn.Tanh,
        contextual_cov: bool = False,
        init_std: float = 1.0,
        min_std: float = 1e-5,
        init: str = "default",
        diagonal_cov: bool = False,
    ) -> None:
        super().__init__()
        if init not in ("default", "orthogonal"):
            raise ValueError(f"init must be 'default' or 'orthogonal', got {init!r}")
        for name, value in (("context_dim", context_dim), ("num_params", num_params)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value}")
        hidden = list(hidden)
        if not hidden or any(int(h) != h or h < 1 for h in hidden):
            raise ValueError(f"hidden must be a non-empty list of positive sizes, got {hidden}")
        self.num_params = int(num_params)
        self.contextual_cov = bool(contextual_cov)
        self.diagonal_cov = bool(diagonal_cov)
        self.chol = CholeskyHead(self.num_params, min_std, init_std, diagonal=self.diagonal_cov)
        self.body = MLP(in_features=context_dim, out_features=hidden[-1], num_cells=hidden[:-1],
                        activation_class=activation, activate_last_layer=True)
        self.mean_head = nn.Linear(hidden[-1], self.num_params)
        if self.contextual_cov:
            self.cov_head = nn.Linear(hidden[-1], self.chol.num_raw)
            nn.init.zeros_(self.cov_head.weight)
            nn.init.zeros_(self.cov_head.bias)
        else:
            self.cov_raw = nn.Parameter(torch.zeros(self.chol.num_raw))
        if init == "orthogonal":
            orthogonal_init_(self.body, output_gain=HIDDEN_GAIN)  # every body layer is hidden
            orthogonal_init_(self.mean_head, output_gain=MEAN_HEAD_GAIN)
        else:
            nn.init.uniform_(self.mean_head.weight, -1e-3, 1e-3)
            nn.init.zeros_(self.mean_head.bias)

    def shared_scale_tril(self) -> torch.Tensor:
        """The non-contextual Cholesky factor ``[P, P]``."""
        if self.contextual_cov:
            raise RuntimeError("the covariance is contextual; call the network on a context")
        return self.chol(self.cov_raw)

    @torch.no_grad()
    def set_shared_scale_tril(self, scale_tril: torch.Tensor) -> None:
        """Sets the non-contextual factor to ``scale_tril`` ``[P, P]`` (BBRL's ``set_variance``:
        the covariance becomes the projected one)."""
        if self.contextual_cov:
            raise RuntimeError("the covariance is contextual; it has no shared factor to set")
        if scale_tril.shape != (self.num_params, self.num_params):
            raise ValueError(f"scale_tril must be [{self.num_params}, {self.num_params}], "
                             f"got {tuple(scale_tril.shape)}")
        self.cov_raw.copy_(self.chol.inverse(scale_tril.to(self.cov_raw)))

    def forward(self, context: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        features = self.body(context)
        loc = self.mean_head(features)
        if self.contextual_cov:
            scale_tril = self.chol(self.cov_head(features))
        else:
            scale_tril = self.shared_scale_tril().expand(*loc.shape[:-1], -1, -1)
        return loc, scale_tril


class _TimingViolation(nn.Module):
    """MP parameters ``[*, P]`` -> distance of their timing outside its bounds ``[*, 1]``."""

    def __init__(self, prodmp: ProDMP) -> None:
        super().__init__()
        self.prodmp = prodmp

    def forward(self, params: torch.Tensor) -> torch.Tensor:
        return self.prodmp.timing_violation(params).unsqueeze(-1)


def make_mp_actor(
    net: GaussianMPPolicyNet,
    prodmp: ProDMP,
    num_steps: int,
    context_key: str = "observation",
    params_key: str = "mp_params",
    log_prob_key: str | None = None,
    action_keys: Sequence = (("action", "pos"), ("action", "vel")),
    boundary_keys: Sequence = ("init_time", "init_pos", "init_vel"),
) -> tuple[ProbabilisticActor, TensorDictSequential]:
    """Builds the parameter actor and the full policy (actor followed by the ProDMP).

    The actor reads ``context_key`` and writes ``loc``, ``scale_tril`` and ``params_key`` (and
    the parameters' log-probability at ``log_prob_key`` if one is given; TCE's loss does not use
    it: it scores segments); the policy additionally writes the desired trajectory at
    ``action_keys`` and, for a ProDMP with timing bounds, the sampled timing's distance outside
    them at ``("action", "timing_violation")`` [1] (the episodic env's black-box rule penalises it). Under ``ExplorationType.DETERMINISTIC`` the parameters are the mean.

    Returns:
        ``(actor, policy)``.
    """
    if net.num_params != prodmp.num_params:
        raise ValueError(
            f"the policy outputs {net.num_params} parameters but the ProDMP takes {prodmp.num_params}"
        )
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=[context_key], out_keys=["loc", "scale_tril"]),
        in_keys=["loc", "scale_tril"],
        out_keys=[params_key],
        distribution_class=MultivariateNormal,
        return_log_prob=log_prob_key is not None,
        **({"log_prob_key": log_prob_key} if log_prob_key is not None else {}),
    )
    trajectory = ProDMPModule(prodmp, num_steps=num_steps,
                              in_keys=[params_key, *boundary_keys], out_keys=list(action_keys))
    if prodmp.tau_bound is None and prodmp.delay_bound is None:
        return actor, TensorDictSequential(actor, trajectory)
    violation = TensorDictModule(_TimingViolation(prodmp), in_keys=[params_key],
                                 out_keys=[TIMING_VIOLATION_KEY])
    return actor, TensorDictSequential(actor, trajectory, violation)
