"""Shared helpers for the projection tests, and tests of the Gaussian divergence helpers.

The helpers (random SPD factors with a prescribed condition number, NumPy reference
divergences) are imported by the other ``test_projections_*`` files.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import torch
from torch.distributions import MultivariateNormal, Normal, kl_divergence

from torchrl_tce.projections import gaussian_entropy, kl_cov, kl_mean
from torchrl_tce.projections import kl_divergence as kl_full

pytestmark = pytest.mark.usefixtures("single_thread")

# ----------------------------------------------------------------------------- helpers


def random_scale_tril(
    batch: tuple[int, ...],
    n: int,
    *,
    cond: float = 10.0,
    dtype: torch.dtype = torch.float64,
    generator: torch.Generator | None = None,
    scale: float = 1.0,
) -> torch.Tensor:
    """Cholesky factors of random SPD matrices with condition number ``cond`` (exact)."""
    gauss = torch.randn(*batch, n, n, dtype=torch.float64, generator=generator)
    q, r = torch.linalg.qr(gauss)
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1)).unsqueeze(-2)
    if n == 1:
        eig = torch.ones(1, dtype=torch.float64)
    else:
        eig = torch.logspace(0.0, -math.log10(cond), n, dtype=torch.float64)
    sigma = (q * (scale * eig)) @ q.mT
    sigma = 0.5 * (sigma + sigma.mT)
    return torch.linalg.cholesky(sigma).to(dtype)


def perturb_scale_tril(
    scale_tril: torch.Tensor, size: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """``L (I + size * G)`` with a random lower-triangular ``G`` (positive diagonal kept)."""
    n = scale_tril.shape[-1]
    gauss = torch.randn(scale_tril.shape, dtype=torch.float64, generator=generator)
    eye = torch.eye(n, dtype=torch.float64)
    factor = torch.tril(eye + size * gauss)
    diag = torch.diagonal(factor, dim1=-2, dim2=-1)
    factor = factor - torch.diag_embed(diag) + torch.diag_embed(diag.abs().clamp_min(0.05))
    return (scale_tril.to(torch.float64) @ factor).to(scale_tril.dtype)


def random_problem(batch, n, *, cond=10.0, size=0.3, mean_size=0.5, seed=0, dtype=torch.float64,
                   mixed=True):
    """``(loc, L, old_loc, old_L)``: an old policy and a perturbed new one.

    With ``mixed`` the perturbation sizes vary per row in ``[0, 2] x size`` so that a batch mixes
    rows inside and outside a trust region.
    """
    gen = torch.Generator().manual_seed(seed)
    f64 = torch.float64
    old_L = random_scale_tril(batch, n, cond=cond, generator=gen)
    row = 2.0 * torch.rand(*batch, 1, generator=gen, dtype=f64)
    row = row if mixed else torch.ones_like(row)
    L = perturb_scale_tril(old_L, size * row.unsqueeze(-1), generator=gen)
    old_loc = torch.randn(*batch, n, generator=gen, dtype=f64)
    row = 2.0 * torch.rand(*batch, 1, generator=gen, dtype=f64)
    loc = old_loc + mean_size * row * torch.randn(*batch, n, generator=gen, dtype=f64)
    return tuple(x.to(dtype) for x in (loc, L, old_loc, old_L))


def np_sqrtm(sigma: np.ndarray) -> np.ndarray:
    """Symmetric square root of an SPD matrix (SciPy's, real part)."""
    return np.real(scipy.linalg.sqrtm(sigma))


def np_kl_cov(sigma: np.ndarray, old_sigma: np.ndarray) -> float:
    """Covariance part of KL(N(., sigma) || N(., old_sigma)) from explicit matrices."""
    n = sigma.shape[0]
    _, logdet = np.linalg.slogdet(sigma)
    _, old_logdet = np.linalg.slogdet(old_sigma)
    return 0.5 * (np.trace(np.linalg.solve(old_sigma, sigma)) - n + old_logdet - logdet)


def np_kl_projected_sigma(sigma: np.ndarray, old_sigma: np.ndarray, eta: float) -> np.ndarray:
    """``(1 + eta) (Sigma^-1 + eta Sigma_o^-1)^-1`` with explicit inverses."""
    prec = np.linalg.inv(sigma) + eta * np.linalg.inv(old_sigma)
    return (1.0 + eta) * np.linalg.inv(prec)


# ----------------------------------------------------------------------------- tests


def test_random_scale_tril_has_requested_condition_number():
    gen = torch.Generator().manual_seed(0)
    L = random_scale_tril((3,), 6, cond=1e6, generator=gen)
    eig = torch.linalg.eigvalsh(L @ L.mT)
    cond = eig[..., -1] / eig[..., 0]
    torch.testing.assert_close(cond, torch.full((3,), 1e6, dtype=torch.float64), rtol=1e-5, atol=0)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_kl_parts_match_torch_distributions(dtype):
    gen = torch.Generator().manual_seed(1)
    batch, n = (4, 2), 5
    L = random_scale_tril(batch, n, cond=30.0, generator=gen, dtype=dtype)
    L_o = random_scale_tril(batch, n, cond=30.0, generator=gen, dtype=dtype)
    loc = torch.randn(*batch, n, generator=gen, dtype=torch.float64).to(dtype)
    old_loc = torch.randn(*batch, n, generator=gen, dtype=torch.float64).to(dtype)
    expected = kl_divergence(
        MultivariateNormal(loc, scale_tril=L), MultivariateNormal(old_loc, scale_tril=L_o)
    )
    tol = 1e-10 if dtype == torch.float64 else 1e-4
    torch.testing.assert_close(kl_full(loc, L, old_loc, L_o), expected, rtol=tol, atol=tol)
    # The covariance part alone is the KL between zero-mean Gaussians.
    zero = torch.zeros_like(loc)
    expected_cov = kl_divergence(
        MultivariateNormal(zero, scale_tril=L), MultivariateNormal(zero, scale_tril=L_o)
    )
    torch.testing.assert_close(kl_cov(L, L_o), expected_cov, rtol=tol, atol=tol)
    torch.testing.assert_close(
        kl_mean(loc, old_loc, L_o), expected - expected_cov, rtol=10 * tol, atol=10 * tol
    )


def test_diagonal_kl_and_entropy_match_torch_distributions():
    gen = torch.Generator().manual_seed(2)
    std = torch.rand(3, 4, generator=gen, dtype=torch.float64) + 0.2
    old_std = torch.rand(3, 4, generator=gen, dtype=torch.float64) + 0.2
    loc = torch.randn(3, 4, generator=gen, dtype=torch.float64)
    old_loc = torch.randn(3, 4, generator=gen, dtype=torch.float64)
    expected = kl_divergence(Normal(loc, std), Normal(old_loc, old_std)).sum(-1)
    torch.testing.assert_close(kl_full(loc, std, old_loc, old_std, diagonal=True), expected)
    entropy = Normal(loc, std).entropy().sum(-1)
    torch.testing.assert_close(gaussian_entropy(std, diagonal=True), entropy)
    full = MultivariateNormal(loc, scale_tril=torch.diag_embed(std)).entropy()
    torch.testing.assert_close(gaussian_entropy(torch.diag_embed(std)), full)


def test_kl_cov_matches_numpy_explicit_formula_on_ill_conditioned_inputs():
    gen = torch.Generator().manual_seed(3)
    L = random_scale_tril((), 8, cond=1e6, generator=gen)
    L_o = random_scale_tril((), 8, cond=1e6, generator=gen)
    sigma, old_sigma = (L @ L.mT).numpy(), (L_o @ L_o.mT).numpy()
    assert float(kl_cov(L, L_o)) == pytest.approx(np_kl_cov(sigma, old_sigma), rel=1e-7)
