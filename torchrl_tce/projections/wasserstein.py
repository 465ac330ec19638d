"""W2 trust-region projection under the commuting-covariance assumption (closed form).

With the symmetric square roots ``S = Sigma^(1/2)`` and ``S_o = Sigma_o^(1/2)``:

- ``scale_prec=True`` (default, precision-scaled): mean part ``(mu - mu_o)^T Sigma_o^-1 (mu - mu_o)``,
  covariance part ``||S_o^-1 (S - S_o)||_F^2 = tr(Sigma_o^-1 Sigma) + n - 2 tr(S_o^-1 S)``;
- ``scale_prec=False``: mean part ``||mu - mu_o||^2``, covariance part
  ``||S - S_o||_F^2 = tr(Sigma + Sigma_o - 2 S_o S)``.

Where the covariance part exceeds ``eps_cov``: ``eta = sqrt(c_W / eps_cov) - 1``,
``S~ = (S + eta S_o) / (1 + eta)``, which meets the bound with equality in both variants. The
returned Cholesky factor of ``Sigma~ = S~ S~`` comes from a QR decomposition of ``S~``.
The matrix square root has a custom backward (Sylvester equation in the eigenbasis), which stays
finite for repeated eigenvalues.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchrl_tce.projections.base import BaseProjection
from torchrl_tce.projections.frobenius import _positive_diag_transpose
from torchrl_tce.projections.gaussian import mahalanobis_sq

__all__ = ["W2Projection", "sqrtm_spd", "w2_cov_distance"]


class _SqrtmSPD(torch.autograd.Function):
    @staticmethod
    def forward(ctx, sigma: Tensor) -> Tensor:  # noqa: D102
        eigvals, vecs = torch.linalg.eigh(sigma)
        roots = eigvals.clamp_min(torch.finfo(sigma.dtype).tiny).sqrt()
        ctx.save_for_backward(vecs, roots)
        return (vecs * roots.unsqueeze(-2)) @ vecs.mT

    @staticmethod
    def backward(ctx, grad: Tensor) -> Tensor:  # noqa: D102
        vecs, roots = ctx.saved_tensors
        # S dS + dS S = dSigma  =>  (U^T dS U)_ij = (U^T dSigma U)_ij / (s_i + s_j).
        grad_sym = 0.5 * (grad + grad.mT)
        inner = vecs.mT @ grad_sym @ vecs
        inner = inner / (roots.unsqueeze(-1) + roots.unsqueeze(-2))
        return vecs @ inner @ vecs.mT


def sqrtm_spd(sigma: Tensor) -> Tensor:
    """Symmetric square root of SPD matrices ``[*, n, n]`` (differentiable).

    Example:
        >>> sqrtm_spd(torch.diag(torch.tensor([4.0, 9.0])))
        tensor([[2., 0.],
                [0., 3.]])
    """
    return _SqrtmSPD.apply(sigma)


def _square_roots(scale: Tensor, old_scale: Tensor) -> tuple[Tensor, Tensor]:
    return sqrtm_spd(scale @ scale.mT), sqrtm_spd(old_scale @ old_scale.mT)


def w2_cov_distance(
    scale: Tensor,
    old_scale: Tensor,
    diagonal: bool = False,
    scale_prec: bool = True,
    roots: tuple[Tensor, Tensor] | None = None,
) -> Tensor:
    """Covariance part of the (commuting) W2 distance from Cholesky factors or std vectors.

    Args:
        scale, old_scale: new and old Cholesky factors ``[*, n, n]`` (std vectors if diagonal).
        diagonal: scales are std vectors.
        scale_prec: precision-scaled variant ``||S_o^-1 (S - S_o)||_F^2``.
        roots: precomputed ``(S, S_o)`` for full scales.

    Example:
        >>> w2_cov_distance(torch.eye(2) * 2.0, torch.eye(2), scale_prec=False)
        tensor(2.)
    """
    if diagonal:
        diff = scale - old_scale
        return ((diff / old_scale) if scale_prec else diff).square().sum(-1)
    root, old_root = roots if roots is not None else _square_roots(scale, old_scale)
    diff = root - old_root
    if scale_prec:
        # ||S_o^-1 Y||_F^2 = tr(Y^T Sigma_o^-1 Y) = ||L_o^-1 Y||_F^2.
        diff = torch.linalg.solve_triangular(old_scale, diff, upper=False)
    return diff.square().sum((-2, -1))


class W2Projection(BaseProjection):
    """Wasserstein-2 trust-region projection layer (commuting covariances).

    Args:
        eps_mean: bound on the mean part (> 0).
        eps_cov: bound on the covariance part (> 0).
        scale_prec: use the precision-scaled distance (see the module docstring).
        **kwargs: see :class:`~torchrl_tce.projections.base.BaseProjection`.

    Example:
        >>> proj = W2Projection(eps_mean=0.1, eps_cov=0.01)
        >>> res = proj(torch.ones(2), torch.eye(2) * 1.5, torch.zeros(2), torch.eye(2))
        >>> d_mean, d_cov = proj.distance(res.loc, res.scale_tril, torch.zeros(2), torch.eye(2))
        >>> round(float(d_mean), 6), round(float(d_cov), 6)
        (0.1, 0.01)
    """

    name = "w2"

    def __init__(
        self,
        eps_mean: float,
        eps_cov: float,
        *,
        scale_prec: bool = True,
        diagonal: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(eps_mean, eps_cov, diagonal=diagonal, **kwargs)
        self.scale_prec = bool(scale_prec)

    def mean_distance(self, loc: Tensor, old_loc: Tensor, old_scale: Tensor) -> Tensor:
        if self.scale_prec:
            return mahalanobis_sq(loc - old_loc, old_scale, self.diagonal)
        return (loc - old_loc).square().sum(-1)

    def cov_distance(self, scale: Tensor, old_scale: Tensor) -> Tensor:
        return w2_cov_distance(scale, old_scale, self.diagonal, self.scale_prec)

    def _cov_prepare(self, scale: Tensor, old_scale: Tensor) -> tuple[Tensor, Any]:
        if self.diagonal:
            return self.cov_distance(scale, old_scale), None
        roots = _square_roots(scale, old_scale)
        dist = w2_cov_distance(scale, old_scale, False, self.scale_prec, roots=roots)
        return dist, roots

    def _project_cov_rows(
        self, scale: Tensor, old_scale: Tensor, distance: Tensor, aux: Any
    ) -> tuple[Tensor, int, Tensor | None]:
        if self.diagonal:
            c = self.cov_distance(scale, old_scale)
            eta = (torch.sqrt(c / self.eps_cov) - 1.0).unsqueeze(-1)
            return (scale + eta * old_scale) / (1.0 + eta), 0, None
        root, old_root = aux
        c = w2_cov_distance(scale, old_scale, False, self.scale_prec, roots=aux)
        eta = (torch.sqrt(c / self.eps_cov) - 1.0)[:, None, None]
        new_root = (root + eta * old_root) / (1.0 + eta)
        R = torch.linalg.qr(new_root, mode="reduced").R
        return _positive_diag_transpose(R), 0, None

    def extra_repr(self) -> str:
        return super().extra_repr() + f", scale_prec={self.scale_prec}"
