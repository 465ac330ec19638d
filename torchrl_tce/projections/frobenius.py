"""Frobenius trust-region projection (closed form).

Mean part: the Mahalanobis distance ``(mu - mu_o)^T Sigma_o^-1 (mu - mu_o)`` (no factor 1/2).
Covariance part: ``c_F = ||Sigma - Sigma_o||_F^2``; where ``c_F > eps_cov``,
``eta = sqrt(c_F / eps_cov) - 1`` and ``Sigma~ = (Sigma + eta Sigma_o) / (1 + eta)``, so that
``||Sigma~ - Sigma_o||_F^2 = eps_cov`` exactly. The Cholesky factor of ``Sigma~`` comes from a QR
decomposition of the stacked factors ``[L, sqrt(eta) L_o]^T`` (no squared condition number).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchrl_tce.projections.base import BaseProjection
from torchrl_tce.projections.gaussian import mahalanobis_sq

__all__ = ["FrobeniusProjection", "frobenius_cov_distance"]


def frobenius_cov_distance(scale: Tensor, old_scale: Tensor, diagonal: bool = False) -> Tensor:
    """``||Sigma - Sigma_o||_F^2`` from Cholesky factors (or std vectors).

    Example:
        >>> frobenius_cov_distance(torch.eye(2) * 2.0, torch.eye(2))
        tensor(18.)
    """
    if diagonal:
        return (scale.square() - old_scale.square()).square().sum(-1)
    diff = scale @ scale.mT - old_scale @ old_scale.mT
    return diff.square().sum((-2, -1))


def _positive_diag_transpose(R: Tensor) -> Tensor:
    """``R^T`` with rows of ``R`` sign-flipped so that the diagonal is positive."""
    sign = torch.sign(torch.diagonal(R, dim1=-2, dim2=-1))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    return (R * sign.unsqueeze(-1)).mT


class FrobeniusProjection(BaseProjection):
    """Frobenius-norm trust-region projection layer.

    Args:
        eps_mean: bound on the Mahalanobis mean distance (> 0).
        eps_cov: bound on ``||Sigma - Sigma_o||_F^2`` (> 0).
        **kwargs: see :class:`~torchrl_tce.projections.base.BaseProjection`.

    Example:
        >>> proj = FrobeniusProjection(eps_mean=0.1, eps_cov=0.01)
        >>> res = proj(torch.ones(3), torch.eye(3) * 1.2, torch.zeros(3), torch.eye(3))
        >>> d_mean, d_cov = proj.distance(res.loc, res.scale_tril, torch.zeros(3), torch.eye(3))
        >>> round(float(d_mean), 6), round(float(d_cov), 6)
        (0.1, 0.01)
    """

    name = "frobenius"

    def mean_distance(self, loc: Tensor, old_loc: Tensor, old_scale: Tensor) -> Tensor:
        return mahalanobis_sq(loc - old_loc, old_scale, self.diagonal)

    def cov_distance(self, scale: Tensor, old_scale: Tensor) -> Tensor:
        return frobenius_cov_distance(scale, old_scale, self.diagonal)

    def _project_cov_rows(
        self, scale: Tensor, old_scale: Tensor, distance: Tensor, aux: Any
    ) -> tuple[Tensor, int, Tensor | None]:
        # Recomputed with autograd (the distance handed in is detached).
        c = self.cov_distance(scale, old_scale)
        eta = torch.sqrt(c / self.eps_cov) - 1.0
        if self.diagonal:
            var = (scale.square() + eta.unsqueeze(-1) * old_scale.square()) / (1.0 + eta.unsqueeze(-1))
            return torch.sqrt(var), 0, None
        stacked = torch.cat([scale.mT, torch.sqrt(eta)[:, None, None] * old_scale.mT], dim=-2)
        R = torch.linalg.qr(stacked, mode="reduced").R
        factor = _positive_diag_transpose(R)
        return factor / torch.sqrt(1.0 + eta)[:, None, None], 0, None
