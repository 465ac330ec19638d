"""The projected Gaussian policy shared by the episodic losses (TCE, BBRL)."""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from torchrl_tce.layout import require
from torchrl_tce.projections import BaseProjection, gaussian_entropy


class ProjectedPolicy(NamedTuple):
    """A policy ``N(loc, L L^T)`` projected into the trust region of the old one.

    Attributes:
        loc: projected mean ``[*, P]``.
        scale_tril: projected Cholesky factor ``[*, P, P]`` (diagonal for a diagonal
            projection), in the layout of the input factor (shared ``[P, P]`` or per row).
        trust_region_loss: ``beta_TR * mean[d(pi, sg(pi~))]`` (mean part only with
            ``mean_only_trust_region``).
        entropy: entropy of every projected Gaussian (per factor).
        diagnostics: the projection's detached diagnostics.
    """

    loc: torch.Tensor
    scale_tril: torch.Tensor
    trust_region_loss: torch.Tensor
    entropy: torch.Tensor
    diagnostics: dict[str, torch.Tensor]


def _diagonal(scale_tril: torch.Tensor) -> torch.Tensor:
    return scale_tril.diagonal(dim1=-2, dim2=-1)


def project_policy(
    projection: BaseProjection,
    loc: torch.Tensor,
    scale_tril: torch.Tensor,
    old_loc: torch.Tensor,
    old_scale_tril: torch.Tensor,
    *,
    step: int,
    mean_only_trust_region: bool = False,
) -> ProjectedPolicy:
    """Projects ``N(loc, L L^T)`` around ``N(old_loc, L_o L_o^T)`` with ``projection``.

    A diagonal projection (``projection.diagonal``) reads the diagonals of the factors (the
    policy must then be diagonal: its off-diagonal entries would be silently dropped, so they
    are checked) and returns a diagonal factor, exactly diagonal after any number of updates.
    ``mean_only_trust_region``: the trust-region loss keeps only its mean part (for a policy
    whose covariance is set to the projected one after each step instead of being pulled
    towards it).
    """
    diagonal = projection.diagonal
    if diagonal:
        for name, factor in (("scale_tril", scale_tril), ("old scale_tril", old_scale_tril)):
            off = factor - torch.diag_embed(_diagonal(factor))
            if bool((off != 0).any()):
                raise ValueError(
                    f"the projection is diagonal but the {name} has non-zero off-diagonal entries; "
                    "use a diagonal policy (policy.diagonal_cov) or a full projection"
                )
        scale, old_scale = _diagonal(scale_tril), _diagonal(old_scale_tril)
    else:
        scale, old_scale = scale_tril, old_scale_tril
    proj = projection(loc, scale, old_loc, old_scale, step=step)
    if mean_only_trust_region:
        distance = projection.mean_distance(loc, proj.loc.detach(), proj.scale_tril.detach())
        trust_region_loss = projection.trust_region_coef * distance.mean()
    else:
        trust_region_loss = projection.trust_region_loss(loc, scale, proj.loc, proj.scale_tril)
    entropy = gaussian_entropy(proj.scale_tril, diagonal=diagonal)
    proj_scale = torch.diag_embed(proj.scale_tril) if diagonal else proj.scale_tril
    return ProjectedPolicy(proj.loc, proj_scale, trust_region_loss, entropy, proj.diagnostics)


def distribution_params(actor: TensorDictModule, tensordict: TensorDictBase, loc_key: NestedKey,
                        scale_key: NestedKey) -> tuple[torch.Tensor, torch.Tensor]:
    """``(loc, scale_tril)`` of the actor on ``tensordict`` (nothing is sampled)."""
    inputs = tensordict.select(*actor.in_keys, strict=False)
    for key in actor.in_keys:
        require(inputs, key, "the episodic env (the actor's in_keys)")
    get_params = getattr(actor, "get_dist_params", None)
    out = get_params(inputs) if callable(get_params) else actor(inputs)
    return require(out, loc_key, "the actor network"), require(out, scale_key, "the actor network")


def shared_rows(value: torch.Tensor, batch_ndim: int) -> torch.Tensor | None:
    """The common row if ``value`` is an expanded (stride-0) copy over its batch dims."""
    if batch_ndim and all(stride == 0 for stride in value.stride()[:batch_ndim]):
        return value[(0,) * batch_ndim]
    return None


def all_rows_equal(value: torch.Tensor) -> bool:
    flat = value.reshape(value.shape[0], -1)
    return bool((flat == flat[:1]).all())


def stored_policy(tensordict: TensorDictBase, loc_key: NestedKey,
                  scale_key: NestedKey) -> tuple[torch.Tensor, torch.Tensor]:
    """The policy stored with the episodes at collection: ``loc`` and its factor, ``[P, P]``
    when every episode has the same one (a shared covariance)."""
    loc = require(tensordict, loc_key, "the policy at collection")
    scale_tril = require(tensordict, scale_key, "the policy at collection")
    rows = scale_tril.flatten(0, -3) if scale_tril.ndim > 2 else None
    if rows is not None and all_rows_equal(rows):
        scale_tril = rows[0]
    return loc, scale_tril


def old_factor_like(old_loc: torch.Tensor, old_scale: torch.Tensor, shared: bool) -> torch.Tensor:
    """The stored old factor in the layout of the new one: ``[P, P]`` if the new policy's
    covariance is ``shared``, else one per row of ``old_loc``."""
    if not shared:
        rows = old_loc.shape[:-1]
        return old_scale.expand(*rows, -1, -1) if old_scale.ndim == 2 else old_scale
    if old_scale.ndim != 2:
        raise ValueError(
            "the policy's covariance is shared but the stored old scale_tril differs across "
            "episodes: the batch mixes data of several policy versions"
        )
    return old_scale


def check_coefficients(**coefficients: float) -> None:
    """Each named loss coefficient must be a finite float >= 0."""
    for name, value in coefficients.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite float >= 0, got {value}")


def check_clip_epsilon(clip_epsilon: float | None) -> float | None:
    """``clip_epsilon`` as a float in (0, 1), or None (no clipping)."""
    if clip_epsilon is None:
        return None
    if not (isinstance(clip_epsilon, (int, float)) and 0 < clip_epsilon < 1):
        raise ValueError(f"clip_epsilon must be in (0, 1) or None, got {clip_epsilon}")
    return float(clip_epsilon)


def ratio_gain(ratio: torch.Tensor, advantage: torch.Tensor, clip_epsilon: float | None) -> torch.Tensor:
    """``r A``, or PPO's ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` with ``clip_epsilon``."""
    gain = ratio * advantage
    if clip_epsilon is None:
        return gain
    clipped = ratio.clamp(1.0 - clip_epsilon, 1.0 + clip_epsilon) * advantage
    return torch.minimum(gain, clipped)
