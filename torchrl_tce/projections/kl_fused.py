"""Fused KL covariance projection with a hand-written backward pass (the fast path).

Given the new and old factors ``L``, ``L_o``, the whitened factors ``K = L_o^-1 L`` and the
solved multiplier ``eta`` (with ``f'(eta)`` from :mod:`torchrl_tce.projections.kl_solver`), the
forward pass is

    M = I + eta K^T K = C^T C  (C lower triangular, from a Cholesky factorisation of the
                                index-reversed M; C^-1 formed once),
    X = L C^-1,   L~ = sqrt(1 + eta) X,   P = K C^-1   (so that L_o^-1 L~ = sqrt(1 + eta) P),

and ``KL(L~ || L_o) = 1/2 [(1 + eta) ||P||_F^2 - n - n log(1 + eta) - 2 sum log diag P]``
comes for free. The backward pass propagates the output cotangent through ``X`` and ``C``
(one Cholesky backward) and adds the implicit-function-theorem term ``w df/dK`` of ``eta``
(``w = -(d loss / d eta) / f'(eta)``, ``df/dK`` in closed form, see
:mod:`torchrl_tce.projections.kl_solver`), sharing the last product with the Cholesky
backward: seven batched products in all. The cotangent of ``K`` then reaches ``L`` and ``L_o``
through the whitening. Reuse of ``C`` means no refactorisation, and no iteration is
differentiated.

On CPU both passes run over blocks of rows (:func:`row_block_size`), so that a block's dozen
intermediate matrices come from the cache rather than memory: on the 2-core benchmark machine
the backward of 256 float64 rows of dimension 63 took 19 ms in blocks of 32 rows against 48 ms
for the whole batch (measured in isolation). (Running the blocks on the projection thread pool instead gained nothing
there.)

The result equals :func:`torchrl_tce.projections.kl.kl_projected_scale_tril` with
:func:`torchrl_tce.projections.kl_solver.kl_eta_attach` (tested to agree, values and gradients).
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchrl_tce.projections.gaussian import whiten

__all__ = ["kl_cov_projection_fused", "reversed_cholesky", "row_block_size"]

#: Bytes of one ``[rows, n, n]`` block on CPU (about a quarter of a core's L2 cache).
BLOCK_BYTES = 1 << 20


def row_block_size(rows: int, n: int, dtype: torch.dtype, device: torch.device) -> int:
    """Rows per block of the fused passes: ``BLOCK_BYTES`` per ``[rows, n, n]`` stack on CPU,
    all rows at once elsewhere.

    Example:
        >>> row_block_size(256, 63, torch.float64, torch.device("cpu"))
        33
    """
    if device.type != "cpu":
        return max(rows, 1)
    per_row = n * n * torch.finfo(dtype).bits // 8
    return max(1, min(rows, BLOCK_BYTES // per_row))


def _frobenius_inner(A: Tensor, B: Tensor) -> Tensor:
    """Row-wise ``<A, B>_F`` of ``[R, n, n]`` stacks (an elementwise product: batched einsum is
    several times slower on CPU here)."""
    return (A * B).sum((-2, -1))


def _per_row(values: Tensor) -> Tensor:
    """``[R]`` values as ``[R, 1, 1]``, to scale the matrices of a ``[R, n, n]`` stack."""
    return values[:, None, None]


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
    M = gram * _per_row(eta)
    M.diagonal(dim1=-2, dim2=-1).add_(1.0)
    chol_rev, info = torch.linalg.cholesky_ex(M.flip(-2, -1))
    if bool((info != 0).any()):
        raise ValueError(
            "KL projection: I + eta K^T K is not numerically positive definite; the new "
            "and old covariances are too far apart for this dtype (use float64)"
        )
    return chol_rev


def _forward_block(L: Tensor, K: Tensor, eta: Tensor, gram: Tensor, out: Tensor):
    """Writes ``L~`` into ``out``; returns ``(KL after, P, C, C^-1)`` of the block."""
    n = K.shape[-1]
    chol_rev = reversed_cholesky(gram, eta)
    # M = C^T C with C = J chol(J M J)^T J lower triangular, so C^-1 = J chol(J M J)^-T J.
    # M has eigenvalues >= 1 and is used here only when well conditioned (cond <= 1e6),
    # so the explicit triangular inverse is accurate and turns every later solve
    # (forward and backward) into a batched matrix product.
    eye = torch.eye(n, dtype=K.dtype, device=K.device).expand_as(K)
    C_inv = torch.linalg.solve_triangular(chol_rev, eye, upper=False).flip(-2, -1).mT
    C = chol_rev.flip(-2, -1).mT
    P = K @ C_inv
    torch.mul(L @ C_inv, _per_row(torch.sqrt(1.0 + eta)), out=out)  # L~ = s X with X = L C^-1
    kl_after = 0.5 * (
        (1.0 + eta) * torch.linalg.vector_norm(P, dim=(-2, -1)).square()
        - n
        - n * torch.log1p(eta)
        - 2.0 * torch.log(torch.diagonal(P, dim1=-2, dim2=-1)).sum(-1)
    )
    return kl_after, P, C, C_inv


def _backward_block(grad_out, out, K, P, C, C_inv, eta, fprime):
    """``(d loss / dK, d loss / dL at fixed K)`` of one block (lower triangles meaningful)."""
    grad_out = torch.tril(grad_out)
    C_inv_t = C_inv.mT
    # Output path: L~ = s X, X = L C^-1, so grad_L = s grad C^-T and
    # grad_C = -tril(X^T grad_L) = -tril(L~^T grad C^-T).
    grad_c = grad_out @ C_inv_t
    neg_grad_C = (out.mT @ grad_c).tril_()
    grad_L = grad_c.mul_(_per_row(torch.sqrt(1.0 + eta)))
    # Cholesky backward (M = C^T C): grad_M = -C^-1 Psi C^-T with Psi = Psi(-grad_C C^T). It
    # reaches K through dM = eta (dK^T K + K^T dK) as -eta B C^-T with B = P (Psi + Psi^T),
    # and eta through dM/deta = K^T K as -<Psi, P^T P> = -<B, P> / 2 (P^T P is symmetric).
    psi = _psi_(neg_grad_C @ C.mT)
    B = P @ (psi + psi.mT)
    grad_eta = _frobenius_inner(grad_out, out) / (2.0 * (1.0 + eta)) - 0.5 * _frobenius_inner(B, P)
    active = eta > 0
    safe_fprime = torch.where(active, fprime, torch.ones_like(fprime))
    w = torch.where(active, -grad_eta / safe_fprime, torch.zeros_like(grad_eta))
    # Implicit-function-theorem term w df/dK with the closed form (lower triangle)
    # df/dK = (1 + eta) K M^-2 + eta K M^-1 - diag(1 / diag K), where K M^-1 = P C^-T. Both
    # terms share the final product with the output path's -eta B C^-T:
    # grad_K = [w (1 + eta) P C^-T C^-1 + w eta P - eta B] C^-T - w diag(1 / diag K).
    inner = (P @ C_inv_t) @ C_inv
    inner.mul_(_per_row(w * (1.0 + eta))).addcmul_(P, _per_row(w * eta)).addcmul_(B, _per_row(-eta))
    grad_K = inner @ C_inv_t
    grad_K.diagonal(dim1=-2, dim2=-1).sub_(w[:, None] / torch.diagonal(K, dim1=-2, dim2=-1))
    return grad_K, grad_L


class _FusedKLCovProjection(torch.autograd.Function):
    @staticmethod
    def forward(ctx, L: Tensor, old_L: Tensor, K: Tensor, eta: Tensor, fprime: Tensor, gram: Tensor):  # noqa: D102
        rows, n = K.shape[0], K.shape[-1]
        step = row_block_size(rows, n, K.dtype, K.device)
        out = torch.empty_like(K)
        kl_after = K.new_empty(rows)
        ctx.blocks = []
        for lo in range(0, rows, step):
            hi = min(rows, lo + step)
            kl_blk, P, C, C_inv = _forward_block(L[lo:hi], K[lo:hi], eta[lo:hi], gram[lo:hi], out[lo:hi])
            kl_after[lo:hi] = kl_blk
            ctx.blocks.append((lo, hi, P, C, C_inv))
        ctx.save_for_backward(out, old_L, K, eta, fprime)
        ctx.mark_non_differentiable(kl_after)
        return out, kl_after

    @staticmethod
    def backward(ctx, grad_out: Tensor, _grad_kl):  # noqa: D102
        out, old_L, K, eta, fprime = ctx.saved_tensors
        need_L, need_old = ctx.needs_input_grad[:2]
        grad_L = torch.empty_like(out)
        grad_old = torch.empty_like(out) if need_old else None
        for lo, hi, P, C, C_inv in ctx.blocks:
            grad_K, grad_L_direct = _backward_block(
                grad_out[lo:hi], out[lo:hi], K[lo:hi], P, C, C_inv, eta[lo:hi], fprime[lo:hi]
            )
            # K = L_o^-1 L: grad_L += L_o^-T grad_K, grad_L_o = -tril(L_o^-T grad_K K^T).
            grad_white = torch.linalg.solve_triangular(old_L[lo:hi].mT, grad_K, upper=True)
            torch.add(grad_L_direct, grad_white, out=grad_L[lo:hi])
            if need_old:
                torch.tril(grad_white @ K[lo:hi].mT, out=grad_old[lo:hi]).neg_()
        return (grad_L if need_L else None), grad_old, None, None, None, None


def kl_cov_projection_fused(
    scale_tril: Tensor,
    old_scale_tril: Tensor,
    eta: Tensor,
    fprime: Tensor,
    K: Tensor | None = None,
    gram: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Projected Cholesky factors and their KL to the old policy (fast fused path).

    Args:
        scale_tril: new factors ``L`` ``[R, n, n]`` (lower triangular; differentiable).
        old_scale_tril: old factors ``L_o`` ``[R, n, n]`` (lower triangular; differentiable).
        eta: solved multipliers ``[R]`` (> 0; treated as a function of ``K`` in the backward).
        fprime: ``f'(eta)`` ``[R]`` from the solver.
        K: ``L_o^-1 L`` if already computed (detached).
        gram: ``K^T K`` if already computed (detached).

    Returns:
        ``(L~ [R, n, n], KL_cov(L~ || L_o) [R] detached)``.

    Example:
        >>> from torchrl_tce.projections.kl_solver import solve_kl_eta, whitened_eigenvalues
        >>> L = torch.tensor([[[1.5, 0.0], [0.2, 0.7]]], dtype=torch.float64)
        >>> sol = solve_kl_eta(whitened_eigenvalues(L), 0.01)  # old policy: identity
        >>> L_new, kl = kl_cov_projection_fused(L, torch.eye(2, dtype=L.dtype)[None], sol.eta, sol.fprime)
        >>> round(float(kl), 8)
        0.01
    """
    with torch.no_grad():
        if K is None:
            K = whiten(scale_tril, old_scale_tril)
        if gram is None:
            gram = K.mT @ K
    dtype = scale_tril.dtype
    return _FusedKLCovProjection.apply(
        scale_tril,
        old_scale_tril,
        K.detach().to(dtype),
        eta.detach().to(dtype),
        fprime.detach().to(dtype),
        gram.detach().to(dtype),
    )
