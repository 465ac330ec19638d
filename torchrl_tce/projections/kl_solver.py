"""Batched solver for the Lagrange multiplier of the KL covariance projection.

The covariance part of the KL projection (Otto et al., 2021) minimises
``KL(Sigma~ || Sigma)`` subject to ``KL(Sigma~ || Sigma_o) <= eps``. Its stationary point is

    Sigma~(eta)^-1 = (Sigma^-1 + eta * Sigma_o^-1) / (1 + eta),

and the multiplier ``eta > 0`` of an active bound solves ``f(eta) = eps`` with
``f(eta) = KL(Sigma~(eta) || Sigma_o)`` (the derivative of the convex dual, monotone in eta).

Whitening with the old Cholesky factor turns this into a problem on the eigenvalues
``lambda_i`` of ``A = K K^T``, ``K = L_o^-1 L``: the whitened ``Sigma~(eta)`` has the eigenvalues
``s_i = (1 + eta) lambda_i / (1 + eta lambda_i)``, so with ``d_i = s_i - 1``

    f(eta)  = 1/2 sum_i (d_i - log(1 + d_i)),   d_i = (lambda_i - 1) / (1 + eta lambda_i),
    f'(eta) = -1 / (2 (1 + eta)) sum_i d_i^2.

One batched eigenvalue computation per call, then a safeguarded Newton iteration on
``log f`` as a function of ``log eta`` (a bracketing bisection takes over whenever a Newton step
leaves the bracket) solves all rows at once in a handful of iterations.

The backward pass follows from the implicit function theorem on ``f(eta, theta) = eps``:
``d eta = -(df/dtheta) dtheta / f'(eta)``. ``f`` is the spectral function ``1/2 tr phi(A)`` with
``phi'(lambda) = (lambda - 1) / (lambda (1 + eta lambda)^2)``, which gives the closed form

    df/dK = (K - K^-T) M^-2 = (1 + eta) K M^-2 + eta K M^-1 - K^-T,   M = I + eta K^T K,

so no iteration is differentiated and no eigenvectors are needed; since ``K`` is lower
triangular only the lower triangle of ``df/dK`` is used, where ``K^-T`` reduces to
``diag(1 / diag K)``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from torchrl_tce.projections._parallel import batch_parallel, run_chunks

__all__ = [
    "KLEtaSolution",
    "solve_kl_eta",
    "kl_eta_full",
    "kl_eta_diag",
    "kl_eta_attach",
    "kl_dual_terms",
    "whitened_eigenvalues",
    "gram_and_whitened_eigenvalues",
]


class KLEtaSolution:
    """Result of :func:`solve_kl_eta` (plain container, all tensors detached).

    Attributes:
        eta: multipliers, shape ``[R]`` (zero where the bound already holds).
        fprime: ``f'(eta)`` at the solution, shape ``[R]`` (negative; unused where ``eta = 0``).
        iterations: number of solver iterations taken (the maximum over rows).
    """

    __slots__ = ("eta", "fprime", "iterations")

    def __init__(self, eta: Tensor, fprime: Tensor, iterations: int) -> None:
        self.eta = eta
        self.fprime = fprime
        self.iterations = iterations


def kl_dual_terms(lam: Tensor, eta: Tensor) -> tuple[Tensor, Tensor]:
    """``f(eta)`` and ``f'(eta)`` for whitened eigenvalues ``lam`` ``[R, n]`` and ``eta`` ``[R]``.

    Example:
        >>> lam = torch.tensor([[4.0, 1.0]], dtype=torch.float64)
        >>> f, _ = kl_dual_terms(lam, torch.zeros(1, dtype=torch.float64))
        >>> round(float(f), 6) == round(0.5 * (3.0 - math.log(4.0)), 6)
        True
    """
    eta_col = eta.unsqueeze(-1)
    d = (lam - 1.0) / (1.0 + eta_col * lam)
    # log(1 + d) = log(s): log1p(d) is accurate near d = 0, the explicit form
    # log(1 + eta) + log(lam) - log(1 + eta lam) when lam is tiny (1 + d rounds to 0).
    log_s = torch.where(
        d.abs() < 0.5,
        torch.log1p(d),
        torch.log1p(eta_col) + torch.log(lam) - torch.log1p(eta_col * lam),
    )
    f = 0.5 * (d - log_s).sum(-1)
    fprime = -0.5 * d.square().sum(-1) / (1.0 + eta)
    return f, fprime


@torch.no_grad()
def solve_kl_eta(
    lam: Tensor,
    eps: float,
    *,
    rtol: float = 1e-10,
    max_iter: int = 60,
) -> KLEtaSolution:
    """Solve ``f(eta) = eps`` for every row of whitened eigenvalues ``lam``.

    The computation runs in float64 whatever the input dtype (it costs ``O(R n)`` per
    iteration). Rows with ``f(0) <= eps`` get ``eta = 0``.

    Args:
        lam: positive eigenvalues of the whitened new covariance, shape ``[R, n]``.
        eps: the bound on ``KL(Sigma~ || Sigma_o)``, positive.
        rtol: stop when ``|f(eta) / eps - 1| <= rtol`` (or the bracket has collapsed).
        max_iter: iteration cap.

    Returns:
        A :class:`KLEtaSolution` with ``eta`` and ``fprime`` in float64.

    Example:
        >>> lam = torch.tensor([[3.0, 0.5, 1.2]], dtype=torch.float64)
        >>> sol = solve_kl_eta(lam, 0.01)
        >>> f, _ = kl_dual_terms(lam, sol.eta)
        >>> bool(torch.allclose(f, torch.tensor([0.01], dtype=torch.float64)))
        True
    """
    lam = lam.to(torch.float64)
    rows = lam.shape[0]
    zero = lam.new_zeros(rows)
    f0, _ = kl_dual_terms(lam, zero)
    active = f0 > eps
    # Exact in the small-perturbation limit, where f(eta) ~ f(0) / (1 + eta)^2.
    eta = torch.where(active, (f0 / eps).clamp_min(1.0).sqrt() - 1.0, zero)
    eta = torch.where(active & (eta <= 0), torch.full_like(eta, 1e-12), eta)
    lo = zero.clone()
    hi = torch.full_like(eta, math.inf)
    log_eps = math.log(eps)
    fprime = zero.clone()
    iterations = 0
    todo = active.clone()
    while bool(todo.any()) and iterations < max_iter:
        iterations += 1
        f, fp = kl_dual_terms(lam, eta)
        fprime = torch.where(todo, fp, fprime)
        above = f > eps
        lo = torch.where(todo & above, eta, lo)
        hi = torch.where(todo & ~above, eta, hi)
        collapsed = torch.isfinite(hi) & (hi - lo <= 1e-15 * hi)
        converged = ((f / eps - 1.0).abs() <= rtol) | collapsed
        todo = todo & ~converged
        # Newton on g(x) = log f(e^x) - log eps: x <- x - g / g', g' = eta f' / f.
        step = (torch.log(f) - log_eps) * f / (eta * fp)
        # A Newton step changes eta by at most a factor e^10 (f is flat in log eta when a tiny
        # eigenvalue dominates, which would otherwise overshoot to overflow).
        proposal = (eta * torch.exp(-step.clamp(-10.0, 10.0))).clamp_max(1e200)
        inside = torch.isfinite(proposal) & (proposal > lo) & (proposal < hi)
        fallback = torch.where(
            torch.isinf(hi),
            4.0 * eta,
            torch.where(lo > 0, torch.sqrt(lo * hi), 0.5 * hi),
        )
        eta = torch.where(todo, torch.where(inside, proposal, fallback), eta)
    if bool(todo.any()):
        # Not converged within max_iter: return the feasible end of the bracket.
        eta = torch.where(todo & torch.isfinite(hi), hi, eta)
        _, fp = kl_dual_terms(lam, eta)
        fprime = torch.where(todo, fp, fprime)
    return KLEtaSolution(eta, fprime, iterations)


#: Rows of ``K K^T`` with a larger condition number get their eigenvalues from an SVD of ``K``.
_SVD_FALLBACK_COND = 1e7


def _svd_fallback(K: Tensor, lam: Tensor) -> Tensor:
    """Eigenvalues of ill-conditioned rows (``lam`` from ``eigvalsh``) recomputed by an SVD."""
    tiny = torch.finfo(torch.float64).tiny
    lam = lam.clamp_min(tiny)
    ill = lam[:, -1] > _SVD_FALLBACK_COND * lam[:, 0]
    if bool(ill.any()):
        idx = ill.nonzero().squeeze(-1)
        sv = torch.linalg.svdvals(K[idx].to(torch.float64)).flip(-1)
        lam = lam.index_copy(0, idx, sv.square().clamp_min(tiny))
    return lam


def _whitened_eigenvalues(K: Tensor, gram: Tensor | None = None, parallel: bool = False) -> Tensor:
    """Eigenvalues of ``K K^T`` (equivalently of ``K^T K``) in float64, clamped positive.

    ``eigvalsh`` resolves the small eigenvalues only to ~machine eps x cond(K K^T) relative;
    rows whose condition number exceeds ``_SVD_FALLBACK_COND`` are recomputed as squared
    singular values of ``K`` (relative error ~eps x cond(K)), which is slower. ``gram`` may
    pass a precomputed ``K^T K``; ``parallel`` uses the projection thread pool.
    """
    if gram is None:
        return gram_and_whitened_eigenvalues(K.to(torch.float64), parallel)[1]
    eigvalsh = torch.linalg.eigvalsh
    gram = gram.to(torch.float64)
    return _svd_fallback(K, batch_parallel(eigvalsh, gram) if parallel else eigvalsh(gram))


def gram_and_whitened_eigenvalues(K: Tensor, parallel: bool = False) -> tuple[Tensor, Tensor]:
    """``(K^T K in K's dtype, eigenvalues in float64)``; with ``parallel`` both are computed per
    row chunk on the projection thread pool (:mod:`torchrl_tce.projections._parallel`).

    Example:
        >>> K = torch.diag(torch.tensor([2.0, 0.5], dtype=torch.float64))[None]
        >>> gram, lam = gram_and_whitened_eigenvalues(K)
        >>> gram[0].diagonal(), lam
        (tensor([4.0000, 0.2500], dtype=torch.float64), tensor([[0.2500, 4.0000]], dtype=torch.float64))
    """
    if not parallel:
        gram = K.mT @ K
        return gram, _svd_fallback(K, torch.linalg.eigvalsh(gram.to(torch.float64)))
    gram = torch.empty_like(K)
    lam = torch.empty(K.shape[:-1], dtype=torch.float64, device=K.device)

    def chunk(lo: int, hi: int) -> None:
        block = gram[lo:hi]
        block.copy_(K[lo:hi].mT @ K[lo:hi])
        lam[lo:hi] = torch.linalg.eigvalsh(block.to(torch.float64))

    run_chunks(chunk, K.shape[0], K.device)
    return gram, _svd_fallback(K, lam)


def whitened_eigenvalues(K: Tensor, gram: Tensor | None = None) -> Tensor:
    """Eigenvalues of ``K K^T`` (float64, ascending) as used by the full-covariance solver.

    Example:
        >>> whitened_eigenvalues(torch.diag(torch.tensor([[2.0, 0.5]], dtype=torch.float64)[0])[None])
        tensor([[0.2500, 4.0000]], dtype=torch.float64)
    """
    return _whitened_eigenvalues(K, gram)


def _eta_grad_full(K: Tensor, eta: Tensor, fprime: Tensor, grad_eta: Tensor) -> Tensor:
    """``grad_eta * d eta / dK`` by the implicit function theorem (lower triangle only)."""
    active = eta > 0
    eta_b = eta[:, None, None]
    # M = I + eta K^T K = R^T R from a QR of [I; sqrt(eta) K] (no squared condition number;
    # this path also serves the ill-conditioned rows).
    eye = torch.eye(K.shape[-1], dtype=K.dtype, device=K.device).expand_as(K)
    R = torch.linalg.qr(torch.cat([eye, torch.sqrt(eta_b) * K], dim=-2), mode="r").R

    def solve_M(B: Tensor) -> Tensor:
        tmp = torch.linalg.solve_triangular(R.mT, B, upper=False)
        return torch.linalg.solve_triangular(R, tmp, upper=True)

    # df/dK = (K - K^-T) M^-2 = (1 + eta) K M^-2 + eta K M^-1 - K^-T. Only the lower
    # triangle matters (K is lower triangular), and tril(K^-T) = diag(1 / diag K).
    K_Minv = solve_M(K.mT)  # (K M^-1)^T
    K_Minv2 = solve_M(K_Minv)  # (K M^-2)^T
    df_dK = torch.tril(((1.0 + eta_b) * K_Minv2 + eta_b * K_Minv).mT)
    df_dK.diagonal(dim1=-2, dim2=-1).sub_(1.0 / torch.diagonal(K, dim1=-2, dim2=-1))
    safe_fprime = torch.where(active, fprime, torch.ones_like(fprime))
    weight = torch.where(active, -grad_eta / safe_fprime, torch.zeros_like(fprime))
    return df_dK * weight[:, None, None]


class _KLEtaFull(torch.autograd.Function):
    """``eta(K)`` for full covariances, with the implicit-function-theorem backward."""

    @staticmethod
    def forward(ctx, K: Tensor, eps: float, rtol: float, max_iter: int):  # noqa: D102
        lam = _whitened_eigenvalues(K)
        sol = solve_kl_eta(lam, eps, rtol=rtol, max_iter=max_iter)
        # Condition number of M = I + eta K^T K, used to pick the projection formula.
        cond_m = (1.0 + sol.eta * lam[:, -1]) / (1.0 + sol.eta * lam[:, 0])
        eta = sol.eta.to(K.dtype)
        fprime = sol.fprime.to(K.dtype)
        ctx.save_for_backward(K, eta, fprime)
        ctx.mark_non_differentiable(fprime, cond_m)
        return eta, fprime, torch.tensor(sol.iterations), cond_m

    @staticmethod
    def backward(ctx, grad_eta: Tensor, _grad_fprime, _grad_iters, _grad_cond):  # noqa: D102
        K, eta, fprime = ctx.saved_tensors
        return _eta_grad_full(K, eta, fprime, grad_eta), None, None, None


class _KLEtaGiven(torch.autograd.Function):
    """Attach the implicit-function-theorem gradient to an already solved ``eta``."""

    @staticmethod
    def forward(ctx, K: Tensor, eta: Tensor, fprime: Tensor):  # noqa: D102
        ctx.save_for_backward(K, eta, fprime)
        return eta.clone()

    @staticmethod
    def backward(ctx, grad_eta: Tensor):  # noqa: D102
        K, eta, fprime = ctx.saved_tensors
        return _eta_grad_full(K, eta, fprime, grad_eta), None, None


def kl_eta_attach(K: Tensor, eta: Tensor, fprime: Tensor) -> Tensor:
    """``eta`` (solved for ``K``, detached) made differentiable w.r.t. ``K`` via the IFT."""
    return _KLEtaGiven.apply(K, eta.detach(), fprime.detach())


class _KLEtaDiag(torch.autograd.Function):
    """``eta(lambda)`` for diagonal covariances, with the implicit-function-theorem backward."""

    @staticmethod
    def forward(ctx, lam: Tensor, eps: float, rtol: float, max_iter: int):  # noqa: D102
        sol = solve_kl_eta(lam, eps, rtol=rtol, max_iter=max_iter)
        eta = sol.eta.to(lam.dtype)
        fprime = sol.fprime.to(lam.dtype)
        ctx.save_for_backward(lam, eta, fprime)
        ctx.mark_non_differentiable(fprime)
        return eta, fprime, torch.tensor(sol.iterations)

    @staticmethod
    def backward(ctx, grad_eta: Tensor, _grad_fprime, _grad_iters):  # noqa: D102
        lam, eta, fprime = ctx.saved_tensors
        active = eta > 0
        eta_col = eta.unsqueeze(-1)
        df_dlam = 0.5 * (lam - 1.0) / (lam * (1.0 + eta_col * lam).square())
        safe_fprime = torch.where(active, fprime, torch.ones_like(fprime))
        weight = torch.where(active, -grad_eta / safe_fprime, torch.zeros_like(fprime))
        return df_dlam * weight.unsqueeze(-1), None, None, None


def kl_eta_full(
    K: Tensor, eps: float, *, rtol: float = 1e-10, max_iter: int = 60
) -> tuple[Tensor, int, Tensor]:
    """Differentiable multiplier ``eta`` for whitened Cholesky factors ``K = L_o^-1 L``.

    Args:
        K: lower-triangular whitened factors, shape ``[R, n, n]``.
        eps: covariance bound.
        rtol, max_iter: solver settings (see :func:`solve_kl_eta`).

    Returns:
        ``(eta [R], iterations, cond_m [R])``; ``eta`` is differentiable w.r.t. ``K`` (implicit
        function theorem; zero gradient on rows with ``eta = 0``); ``cond_m`` is the (detached,
        float64) condition number of ``I + eta K^T K``.

    Example:
        >>> K = torch.tensor([[[2.0, 0.0], [0.3, 0.5]]], dtype=torch.float64, requires_grad=True)
        >>> eta, iters, _ = kl_eta_full(K, 0.05)
        >>> eta.sum().backward()
        >>> bool(K.grad.abs().sum() > 0)
        True
    """
    eta, _, iters, cond_m = _KLEtaFull.apply(K, eps, rtol, max_iter)
    return eta, int(iters), cond_m


def kl_eta_diag(
    lam: Tensor, eps: float, *, rtol: float = 1e-10, max_iter: int = 60
) -> tuple[Tensor, int]:
    """Differentiable multiplier ``eta`` for diagonal variance ratios ``lam = (std / std_o)^2``.

    Args:
        lam: variance ratios, shape ``[R, n]``.
        eps: covariance bound.
        rtol, max_iter: solver settings (see :func:`solve_kl_eta`).

    Returns:
        ``(eta [R], iterations)``; ``eta`` is differentiable w.r.t. ``lam``.

    Example:
        >>> lam = torch.tensor([[4.0, 0.25]], dtype=torch.float64, requires_grad=True)
        >>> eta, _ = kl_eta_diag(lam, 0.1)
        >>> eta.sum().backward()
        >>> lam.grad.shape
        torch.Size([1, 2])
    """
    eta, _, iters = _KLEtaDiag.apply(lam, eps, rtol, max_iter)
    return eta, int(iters)
