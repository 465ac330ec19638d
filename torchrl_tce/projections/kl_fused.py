"""Fused KL covariance projection with a hand-written backward pass (the fast path).

Given the whitened factors ``K = L_o^-1 L``, the new factors ``L`` and the solved multiplier
``eta`` (with ``f'(eta)`` from :mod:`torchrl_tce.projections.kl_solver`), the forward pass is

    M = I + eta K^T K = C^T C  (C lower triangular, from a Cholesky factorisation of the
                                index-reversed M; C^-1 formed once),
    X = L C^-1,   L~ = sqrt(1 + eta) X,   P = K C^-1   (so that L_o^-1 L~ = sqrt(1 + eta) P),

and ``KL(L~ || L_o) = 1/2 [(1 + eta) ||P||_F^2 - n - n log(1 + eta) - 2 sum log diag P]``
comes for free. The backward pass propagates the output cotangent through ``X`` and ``C``
(one Cholesky backward) and adds the implicit-function-theorem term of ``eta``: with
``w = -(d loss / d eta) / f'(eta)``, the cotangent ``w * df/dP`` is pushed back through the same
``P = K C^-1`` map, so both contributions share one Cholesky backward. Reuse of ``C`` means no
refactorisation, and no iteration is differentiated.

The result equals :func:`torchrl_tce.projections.kl.kl_projected_scale_tril` with
:func:`torchrl_tce.projections.kl_solver.kl_eta_attach` (tested to agree, values and gradients).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchrl_tce.projections._parallel import batch_parallel

__all__ = ["kl_cov_projection_fused", "reversed_cholesky", "whiten_rows"]


def _solve_lower(A: Tensor, B: Tensor) -> Tensor:
    return torch.linalg.solve_triangular(A, B, upper=False)


def _solve_lower_transposed(A: Tensor, B: Tensor) -> Tensor:
    return torch.linalg.solve_triangular(A.mT, B, upper=True)


class _WhitenRows(torch.autograd.Function):
    """``K = L_o^-1 L`` for ``[R, n, n]`` factors, with thread-parallel solves on CPU."""

    @staticmethod
    def forward(ctx, old_L: Tensor, L: Tensor) -> Tensor:  # noqa: D102
        K = batch_parallel(_solve_lower, old_L, L)
        ctx.save_for_backward(old_L, K)
        return K

    @staticmethod
    def backward(ctx, grad_K: Tensor):  # noqa: D102
        old_L, K = ctx.saved_tensors
        grad_L = batch_parallel(_solve_lower_transposed, old_L, grad_K.contiguous())
        grad_old = -torch.tril(grad_L @ K.mT) if ctx.needs_input_grad[0] else None
        return grad_old, grad_L


def whiten_rows(scale_tril: Tensor, old_scale_tril: Tensor) -> Tensor:
    """``L_o^-1 L`` row by row (same shapes ``[R, n, n]``); only lower triangles are read.

    Example:
        >>> whiten_rows(torch.eye(2)[None] * 3.0, torch.eye(2)[None] * 1.5)
        tensor([[[2., 0.],
                 [0., 2.]]])
    """
    return _WhitenRows.apply(old_scale_tril, scale_tril)


def _frobenius_inner(A: Tensor, B: Tensor) -> Tensor:
    """Row-wise ``<A, B>_F`` of ``[R, n, n]`` stacks (an elementwise product: batched einsum is
    several times slower on CPU here)."""
    return (A * B).sum((-2, -1))


def _psi_(W: Tensor) -> Tensor:
    """Strictly lower triangle of ``W`` plus half its diagonal (in place: ``W`` is scratch)."""
    W.tril_()
    W.diagonal(dim1=-2, dim2=-1).mul_(0.5)
    return W


def reversed_cholesky(gram: Tensor, eta: Tensor) -> Tensor:
    """Lower Cholesky factor of the index-reversed ``M = I + eta K^T K`` (``gram = K^T K``).

    With ``J`` the index reversal and ``R = chol(J M J)``, ``C = J R^T J`` is lower triangular
    with ``M = C^T C``. Differentiable (it is also used on the autograd fallback path).
    """
    M = gram * eta[:, None, None]
    M.diagonal(dim1=-2, dim2=-1).add_(1.0)
    chol_rev, info = torch.linalg.cholesky_ex(M.flip(-2, -1))
    if bool((info != 0).any()):
        raise ValueError(
            "KL projection: I + eta K^T K is not numerically positive definite; the new "
            "and old covariances are too far apart for this dtype (use float64)"
        )
    return chol_rev


class _FusedKLCovProjection(torch.autograd.Function):
    @staticmethod
    def forward(ctx, K: Tensor, L: Tensor, eta: Tensor, fprime: Tensor, gram: Tensor):  # noqa: D102
        n = K.shape[-1]
        chol_rev = reversed_cholesky(gram, eta)
        # M = C^T C with C = J chol(J M J)^T J lower triangular, so C^-1 = J chol(J M J)^-T J.
        # M has eigenvalues >= 1 and is used here only when well conditioned (cond <= 1e6),
        # so the explicit triangular inverse is accurate and turns every later solve
        # (forward and backward) into a batched matrix product.
        eye = torch.eye(n, dtype=K.dtype, device=K.device).expand_as(K)
        C_inv = batch_parallel(_solve_lower, chol_rev, eye).flip(-2, -1).mT
        C = chol_rev.flip(-2, -1).mT
        P = K @ C_inv
        scale = torch.sqrt(1.0 + eta)
        out = (L @ C_inv).mul_(scale[:, None, None])  # L~ = s X with X = L C^-1
        diag_P = torch.diagonal(P, dim1=-2, dim2=-1)
        kl_after = 0.5 * (
            (1.0 + eta) * torch.linalg.vector_norm(P, dim=(-2, -1)).square()
            - n
            - n * torch.log1p(eta)
            - 2.0 * torch.log(diag_P).sum(-1)
        )
        ctx.save_for_backward(out, P, C, C_inv, eta, fprime)
        ctx.mark_non_differentiable(kl_after)
        return out, kl_after

    @staticmethod
    def backward(ctx, grad_out: Tensor, _grad_kl):  # noqa: D102
        out, P, C, C_inv, eta, fprime = ctx.saved_tensors
        eta_b = eta[:, None, None]
        grad_out = torch.tril(grad_out)
        C_inv_t = C_inv.mT
        # Output path: L~ = s X, X = L C^-1, so grad_L = s grad C^-T and
        # grad_C = -tril(X^T grad_L) = -tril(L~^T grad C^-T) (signs folded in below).
        grad_c = grad_out @ C_inv_t
        neg_grad_C_out = (out.mT @ grad_c).tril_()
        grad_L = grad_c.mul_(torch.sqrt(1.0 + eta)[:, None, None])
        # d loss / d eta at fixed K: through s (<grad, X> / (2 s) = <grad, L~> / (2 (1 + eta))),
        # and through M (dM/deta = K^T K), using <C^-1 Psi(W) C^-T, K^T K> = <Psi(W), P^T P>.
        neg_psi_out = _psi_(neg_grad_C_out @ C.mT)
        grad_eta = _frobenius_inner(grad_out, out) / (2.0 * (1.0 + eta))
        grad_eta = grad_eta - _frobenius_inner(neg_psi_out, P.mT @ P)
        active = eta > 0
        safe_fprime = torch.where(active, fprime, torch.ones_like(fprime))
        weight = torch.where(active, -grad_eta / safe_fprime, torch.zeros_like(grad_eta))
        # IFT path: df/dP = (1 + eta) P - diag(1 / diag P), through P = K C^-1.
        grad_P = P * ((1.0 + eta) * weight)[:, None, None]
        grad_P.diagonal(dim1=-2, dim2=-1).sub_(weight[:, None] / torch.diagonal(P, dim1=-2, dim2=-1))
        grad_K = grad_P @ C_inv_t
        neg_grad_C_f = (P.mT @ grad_K).tril_()
        # One Cholesky backward for both paths (M = C^T C): grad_M = C^-1 Psi(grad_C C^T) C^-T,
        # and dM = eta (dK^T K + K^T dK) adds eta K (grad_M + grad_M^T)
        # = eta P (Psi + Psi^T) C^-T (as K C^-1 = P).
        neg_psi = _psi_(neg_grad_C_f @ C.mT).add_(neg_psi_out)
        sym = (neg_psi + neg_psi.mT).mul_(eta_b)
        grad_K = torch.baddbmm(grad_K, P @ sym, C_inv_t, alpha=-1.0)
        return grad_K, grad_L, None, None, None


def kl_cov_projection_fused(
    K: Tensor, scale_tril: Tensor, eta: Tensor, fprime: Tensor, gram: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """Projected Cholesky factors and their KL to the old policy (fast fused path).

    Args:
        K: whitened factors ``L_o^-1 L`` ``[R, n, n]`` (differentiable).
        scale_tril: new factors ``L`` ``[R, n, n]`` (differentiable).
        eta: solved multipliers ``[R]`` (> 0; treated as a function of ``K`` in the backward).
        fprime: ``f'(eta)`` ``[R]`` from the solver.
        gram: ``K^T K`` if already computed (detached).

    Returns:
        ``(L~ [R, n, n], KL_cov(L~ || L_o) [R] detached)``.

    Example:
        >>> from torchrl_tce.projections.kl_solver import solve_kl_eta, whitened_eigenvalues
        >>> L = torch.tensor([[[1.5, 0.0], [0.2, 0.7]]], dtype=torch.float64)
        >>> sol = solve_kl_eta(whitened_eigenvalues(L), 0.01)  # old policy: identity
        >>> L_new, kl = kl_cov_projection_fused(L, L, sol.eta, sol.fprime)
        >>> round(float(kl), 8)
        0.01
    """
    if gram is None:
        with torch.no_grad():
            gram = K.mT @ K
    return _FusedKLCovProjection.apply(
        K, scale_tril, eta.detach(), fprime.detach(), gram.detach().to(K.dtype)
    )
