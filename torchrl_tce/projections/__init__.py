"""Differentiable trust-region projection layers for Gaussian policies (batched, pure PyTorch).

A LossModule calls a projection as

    >>> import torch
    >>> from torchrl_tce.projections import make_projection
    >>> proj = make_projection("kl", eps_mean=0.05, eps_cov=5e-4)
    >>> old_loc, old_L = torch.zeros(8, 4), torch.eye(4).expand(8, 4, 4)
    >>> loc, L = old_loc + 0.5, old_L * 1.1
    >>> res = proj(loc, L, old_loc, old_L)       # projected (loc, scale_tril) + diagnostics
    >>> sorted(res.diagnostics)[:3]
    ['cov_dist_after', 'cov_dist_before', 'frac_cov_projected']
    >>> tr_loss = proj.trust_region_loss(loc, L, res.loc, res.scale_tril)

See :class:`BaseProjection` for the shape conventions (contextual or shared covariances,
diagonal std vectors) and :class:`ProjectionResult` for the diagnostics.
"""

from torchrl_tce.projections.base import BaseProjection, IdentityProjection, ProjectionResult
from torchrl_tce.projections.entropy import EntropySchedule, entropy_projection
from torchrl_tce.projections.factory import PROJECTIONS, make_projection
from torchrl_tce.projections.frobenius import FrobeniusProjection, frobenius_cov_distance
from torchrl_tce.projections.gaussian import (
    gaussian_entropy,
    kl_cov,
    kl_divergence,
    kl_mean,
    mahalanobis_sq,
)
from torchrl_tce.projections.kl import KLProjection
from torchrl_tce.projections.kl_solver import solve_kl_eta
from torchrl_tce.projections.wasserstein import W2Projection, sqrtm_spd, w2_cov_distance

__all__ = [
    "BaseProjection",
    "EntropySchedule",
    "FrobeniusProjection",
    "IdentityProjection",
    "KLProjection",
    "PROJECTIONS",
    "ProjectionResult",
    "W2Projection",
    "entropy_projection",
    "frobenius_cov_distance",
    "gaussian_entropy",
    "kl_cov",
    "kl_divergence",
    "kl_mean",
    "make_projection",
    "mahalanobis_sq",
    "solve_kl_eta",
    "sqrtm_spd",
    "w2_cov_distance",
]
