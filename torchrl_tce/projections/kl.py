"""KL trust-region projection for full (Cholesky) and diagonal Gaussian covariances.

Covariance part (see :mod:`torchrl_tce.projections.kl_solver` for the multiplier): with
``K = L_o^-1 L`` and ``M = I + eta K^T K``, the projected covariance
``Sigma~ = (1 + eta) (Sigma^-1 + eta Sigma_o^-1)^-1`` equals
``(1 + eta) L M^-1 L^T``. Factoring ``M = C C^T`` with ``C`` *upper* triangular (a Cholesky
factorisation of the index-reversed ``M``) gives the lower-triangular factor directly:

    L~ = sqrt(1 + eta) L C^-T,

with no explicit inverse of an ill-conditioned matrix (``M`` has eigenvalues >= 1).

Code paths for full covariances (same result, tested against each other):

- fast path (every projected row has ``cond(M) <= QR_FALLBACK_COND``): one fused autograd
  Function (:mod:`torchrl_tce.projections.kl_fused`) with a hand-written backward that includes
  the implicit-function-theorem term of ``eta``;
- fallback: ``eta`` gets its implicit gradient from
  :func:`~torchrl_tce.projections.kl_solver.kl_eta_attach` and PyTorch differentiates
  :func:`kl_projected_scale_tril`, which factors ill-conditioned rows by QR instead of Cholesky.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from torchrl_tce.projections.base import BaseProjection
from torchrl_tce.projections.gaussian import kl_cov, log_det, whiten
from torchrl_tce.projections.kl_fused import kl_cov_projection_fused, reversed_cholesky
from torchrl_tce.projections.kl_solver import (
    gram_and_whitened_eigenvalues,
    kl_eta_attach,
    kl_eta_diag,
    solve_kl_eta,
)

__all__ = ["KLProjection", "kl_projected_scale_tril", "kl_projected_std"]


#: Rows whose ``M = I + eta K^T K`` is worse conditioned are factored by QR instead of Cholesky.
QR_FALLBACK_COND = 1e6


def _upper_factor_cholesky(K: Tensor, eta: Tensor) -> Tensor:
    """Lower-triangular ``C^T`` with ``C`` upper and ``C C^T = I + eta K^T K`` (via Cholesky)."""
    return reversed_cholesky(K.mT @ K, eta).flip(-2, -1).mT


def _upper_factor_qr(K: Tensor, eta: Tensor) -> Tensor:
    """Same as :func:`_upper_factor_cholesky` from a QR of ``[I; sqrt(eta) K]`` (no squaring).

    With ``X = [I; sqrt(eta) K]`` and ``J`` the index reversal, ``(X J)^T (X J) = J M J = R^T R``;
    then ``C = J R^T J`` is upper triangular with ``C C^T = M`` and ``C^T = J R J``.
    """
    n = K.shape[-1]
    eye = torch.eye(n, dtype=K.dtype, device=K.device).expand_as(K)
    stacked = torch.cat([eye, torch.sqrt(eta)[:, None, None] * K], dim=-2).flip(-1)
    R = torch.linalg.qr(stacked, mode="reduced").R
    sign = torch.sign(torch.diagonal(R, dim1=-2, dim2=-1))
    R = R * torch.where(sign == 0, torch.ones_like(sign), sign).unsqueeze(-1)
    return R.flip(-2, -1)


def kl_projected_scale_tril(
    scale_tril: Tensor, K: Tensor, eta: Tensor, cond_m: Tensor | None = None
) -> Tensor:
    """Cholesky factor of ``(1 + eta) (Sigma^-1 + eta Sigma_o^-1)^-1`` (differentiable).

    Args:
        scale_tril: new factors ``L`` ``[R, n, n]``.
        K: whitened factors ``L_o^-1 L`` ``[R, n, n]``.
        eta: multipliers ``[R]`` (>= 0).
        cond_m: condition numbers of ``I + eta K^T K`` ``[R]``; rows above
            ``QR_FALLBACK_COND`` use the (slower, more accurate) QR factorisation.

    Example:
        >>> L = torch.eye(2, dtype=torch.float64)[None] * 2.0
        >>> L_o = torch.eye(2, dtype=torch.float64)[None]
        >>> eta = torch.tensor([1.0], dtype=torch.float64)
        >>> kl_projected_scale_tril(L, L, eta)[0].diagonal()  # (2 / (1/4 + 1))^(1/2)
        tensor([1.2649, 1.2649], dtype=torch.float64)
    """
    ill = None if cond_m is None else cond_m > QR_FALLBACK_COND
    if ill is None or not bool(ill.any()):
        C_t = _upper_factor_cholesky(K, eta)
    elif bool(ill.all()):
        C_t = _upper_factor_qr(K, eta)
    else:
        idx_ill, idx_ok = ill.nonzero().squeeze(-1), (~ill).nonzero().squeeze(-1)
        C_t = torch.empty_like(K).index_copy(0, idx_ok, _upper_factor_cholesky(K[idx_ok], eta[idx_ok]))
        C_t = C_t.index_copy(0, idx_ill, _upper_factor_qr(K[idx_ill], eta[idx_ill]))
    X = torch.linalg.solve_triangular(C_t, scale_tril, upper=False, left=False)
    return torch.sqrt(1.0 + eta)[:, None, None] * X


def kl_projected_std(std: Tensor, lam: Tensor, eta: Tensor) -> Tensor:
    """Diagonal case: ``std~ = std sqrt((1 + eta) / (1 + eta lam))`` with ``lam = (std/std_o)^2``.

    Example:
        >>> kl_projected_std(torch.tensor([[2.0]]), torch.tensor([[4.0]]), torch.tensor([1.0]))
        tensor([[1.2649]])
    """
    eta_col = eta.unsqueeze(-1)
    return std * torch.sqrt((1.0 + eta_col) / (1.0 + eta_col * lam))


class KLProjection(BaseProjection):
    """KL trust-region projection layer (mean in closed form, covariance by a batched 1-D dual).

    The mean bound is on ``1/2 (mu - mu_o)^T Sigma_o^-1 (mu - mu_o)`` and the covariance bound
    on ``1/2 [tr(Sigma_o^-1 Sigma) - n + log|Sigma_o| - log|Sigma|]``. Only rows whose
    covariance bound is violated enter the solver; the backward pass uses the implicit function
    theorem (no differentiation through the iterations).

    Args:
        eps_mean: bound on the mean part (> 0).
        eps_cov: bound on the covariance part (> 0).
        diagonal: scales are std vectors ``[*, n]``.
        rtol: relative tolerance of the multiplier solve on ``KL_cov = eps_cov``.
        max_iter: solver iteration cap.
        cpu_thread_pool: compute the per-row Gram matrices and eigenvalues of a contextual
            covariance on a pool of single-threaded workers (CPU, 32 rows or more); see
            :mod:`torchrl_tce.projections._parallel`. Off by default.
        **kwargs: ``entropy_schedule``, ``trust_region_coef``, ``cov_compute_dtype``,
            ``validate_args`` (see :class:`~torchrl_tce.projections.base.BaseProjection`).

    Example:
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> proj = KLProjection(eps_mean=0.01, eps_cov=0.005)
        >>> old_L = torch.eye(3, dtype=torch.float64).expand(4, 3, 3)
        >>> L = old_L * 1.5
        >>> loc = torch.randn(4, 3, dtype=torch.float64)
        >>> res = proj(loc, L, torch.zeros(4, 3, dtype=torch.float64), old_L)
        >>> bool(torch.allclose(res.diagnostics["kl_cov_after"], torch.tensor(0.005, dtype=torch.float64)))
        True
    """

    name = "kl"
    _distance_is_kl = True
    _old_scale_lower_only = True

    def __init__(
        self,
        eps_mean: float,
        eps_cov: float,
        *,
        diagonal: bool = False,
        rtol: float = 1e-10,
        max_iter: int = 60,
        cpu_thread_pool: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(eps_mean, eps_cov, diagonal=diagonal, **kwargs)
        if not 0.0 < rtol < 1.0:
            raise ValueError(f"rtol must lie in (0, 1), got {rtol}")
        if int(max_iter) < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        self.rtol = float(rtol)
        self.max_iter = int(max_iter)
        self.cpu_thread_pool = bool(cpu_thread_pool)

    def cov_distance(self, scale: Tensor, old_scale: Tensor) -> Tensor:
        return kl_cov(scale, old_scale, self.diagonal)

    def _cov_prepare(self, scale: Tensor, old_scale: Tensor) -> tuple[Tensor, Any]:
        n = scale.shape[-1]
        if self.diagonal:
            lam = (scale / old_scale).square()
            log_lam = 2.0 * (torch.log(scale) - torch.log(old_scale))
            return 0.5 * (lam - 1.0 - log_lam).sum(-1), lam
        with torch.no_grad():
            K = whiten(scale, old_scale)
            log_ratio = log_det(scale) - log_det(old_scale)
            frob_sq = torch.linalg.vector_norm(K, dim=(-2, -1)).square()
        return 0.5 * (frob_sq - n - log_ratio), K

    def _project_cov_rows(
        self, scale: Tensor, old_scale: Tensor, distance: Tensor, aux: Any
    ) -> tuple[Tensor, int, Tensor | None]:
        if self.diagonal:
            eta, iters = kl_eta_diag(aux, self.eps_cov, rtol=self.rtol, max_iter=self.max_iter)
            return kl_projected_std(scale, aux, eta), iters, None
        K = aux
        with torch.no_grad():
            # gram also gives M = I + eta K^T K
            gram, lam = gram_and_whitened_eigenvalues(K, self.cpu_thread_pool)
            sol = solve_kl_eta(lam, self.eps_cov, rtol=self.rtol, max_iter=self.max_iter)
            cond_m = (1.0 + sol.eta * lam[:, -1]) / (1.0 + sol.eta * lam[:, 0])
        eta, fprime = sol.eta.to(K.dtype), sol.fprime.to(K.dtype)
        if bool((cond_m <= QR_FALLBACK_COND).all()):
            proj, kl_after = kl_cov_projection_fused(scale, old_scale, eta, fprime, K, gram)
            return proj, sol.iterations, kl_after
        # Ill-conditioned rows present: autograd through the QR/Cholesky formula.
        K = whiten(scale, old_scale)
        eta = kl_eta_attach(K, eta, fprime)
        return kl_projected_scale_tril(scale, K, eta, cond_m), sol.iterations, None
