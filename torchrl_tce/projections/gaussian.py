"""Gaussian divergence terms used by the projections, computed from Cholesky factors.

Every function takes the *new* distribution first and the *reference* (old) one second and
supports arbitrary leading batch dimensions that broadcast. A full scale is a lower-triangular
``scale_tril`` ``[*, n, n]``; a diagonal scale is a standard-deviation vector ``[*, n]``.
Triangular solves are used instead of explicit inverses.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

__all__ = [
    "mahalanobis_sq",
    "kl_mean",
    "kl_cov",
    "kl_divergence",
    "log_det",
    "gaussian_entropy",
    "whiten",
]


def whiten(scale_tril: Tensor, old_scale_tril: Tensor) -> Tensor:
    """``K = L_o^-1 L`` (lower triangular); ``K K^T`` is the new covariance in old-whitened space.

    Example:
        >>> L = torch.eye(2) * 2.0
        >>> whiten(L, torch.eye(2))
        tensor([[2., 0.],
                [0., 2.]])
    """
    return torch.linalg.solve_triangular(old_scale_tril, scale_tril, upper=False)


def mahalanobis_sq(diff: Tensor, old_scale: Tensor, diagonal: bool = False) -> Tensor:
    """Squared Mahalanobis norm ``diff^T Sigma_o^-1 diff``, shape ``diff.shape[:-1]``.

    Example:
        >>> mahalanobis_sq(torch.tensor([2.0, 0.0]), torch.eye(2) * 2.0)
        tensor(1.)
    """
    if diagonal:
        return (diff / old_scale).square().sum(-1)
    batch = torch.broadcast_shapes(diff.shape[:-1], old_scale.shape[:-2])
    shared = _shared_matrix(old_scale)
    if shared is not None:
        # one factor for every row (a non-contextual covariance): one solve, many right sides
        rows = diff.expand(*batch, diff.shape[-1]).reshape(-1, diff.shape[-1])
        white = torch.linalg.solve_triangular(shared, rows.T, upper=False)
        return white.square().sum(0).reshape(batch)
    diff = diff.expand(*batch, diff.shape[-1]).unsqueeze(-1)
    white = torch.linalg.solve_triangular(old_scale, diff, upper=False)
    return white.squeeze(-1).square().sum(-1)


def _shared_matrix(matrices: Tensor) -> Tensor | None:
    """The single matrix behind ``matrices`` when it is one matrix or a broadcast (stride-0)
    view of one, else None."""
    if matrices.dim() == 2:
        return matrices
    if all(stride == 0 or size == 1
           for stride, size in zip(matrices.stride()[:-2], matrices.shape[:-2])):
        return matrices[(0,) * (matrices.dim() - 2)]
    return None


def log_det(scale: Tensor, diagonal: bool = False) -> Tensor:
    """``log |Sigma|`` from a Cholesky factor or std vector.

    Example:
        >>> round(float(log_det(torch.eye(3) * math.e)), 4)
        6.0
    """
    diag = scale if diagonal else torch.diagonal(scale, dim1=-2, dim2=-1)
    return 2.0 * torch.log(diag).sum(-1)


def kl_mean(loc: Tensor, old_loc: Tensor, old_scale: Tensor, diagonal: bool = False) -> Tensor:
    """Mean part of ``KL(pi || pi_o)``: ``1/2 (mu - mu_o)^T Sigma_o^-1 (mu - mu_o)``.

    Example:
        >>> round(float(kl_mean(torch.ones(2), torch.zeros(2), torch.eye(2))), 6)
        1.0
    """
    return 0.5 * mahalanobis_sq(loc - old_loc, old_scale, diagonal)


def kl_cov(scale: Tensor, old_scale: Tensor, diagonal: bool = False) -> Tensor:
    """Covariance part ``1/2 [tr(Sigma_o^-1 Sigma) - n + log|Sigma_o| - log|Sigma|]``.

    Example:
        >>> L = torch.eye(2) * 2.0
        >>> bool(torch.isclose(kl_cov(L, torch.eye(2)), torch.tensor(3.0 - 2 * math.log(2.0))))
        True
    """
    n = scale.shape[-1]
    if diagonal:
        log_ratio = 2.0 * (torch.log(scale) - torch.log(old_scale))
        return 0.5 * (torch.exp(log_ratio) - 1.0 - log_ratio).sum(-1)
    K = whiten(scale, old_scale)
    # log|K|^2 = log|Sigma| - log|Sigma_o| from the two diagonals, not from the solve.
    log_ratio = log_det(scale) - log_det(old_scale)
    return 0.5 * (torch.linalg.vector_norm(K, dim=(-2, -1)).square() - n - log_ratio)


def kl_divergence(
    loc: Tensor, scale: Tensor, old_loc: Tensor, old_scale: Tensor, diagonal: bool = False
) -> Tensor:
    """Full ``KL(N(loc, scale) || N(old_loc, old_scale))`` = mean part + covariance part.

    Example:
        >>> round(float(kl_divergence(torch.ones(2), torch.eye(2), torch.zeros(2), torch.eye(2))), 6)
        1.0
    """
    return kl_mean(loc, old_loc, old_scale, diagonal) + kl_cov(scale, old_scale, diagonal)


def gaussian_entropy(scale: Tensor, diagonal: bool = False) -> Tensor:
    """Differential entropy ``n/2 (1 + log 2 pi) + 1/2 log|Sigma|``.

    Example:
        >>> bool(torch.isclose(gaussian_entropy(torch.eye(1)), torch.tensor(0.5 * math.log(2 * math.pi * math.e))))
        True
    """
    n = scale.shape[-1]
    return 0.5 * n * (1.0 + math.log(2.0 * math.pi)) + 0.5 * log_det(scale, diagonal)
