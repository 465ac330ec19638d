"""Frobenius and W2 projections: closed forms against NumPy/SciPy, bounds, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.test_projections_helpers import np_sqrtm, random_problem, random_scale_tril
from torchrl_tce.projections import (
    FrobeniusProjection,
    KLProjection,
    W2Projection,
    frobenius_cov_distance,
    sqrtm_spd,
    w2_cov_distance,
)

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_thread")


def test_frobenius_matches_numpy_closed_form():
    loc, L, old_loc, old_L = random_problem((16,), 4, seed=1)
    eps_mean, eps_cov = 0.1, 0.01
    res = FrobeniusProjection(eps_mean, eps_cov)(loc, L, old_loc, old_L)
    active = 0
    for row in range(16):
        sigma = (L[row] @ L[row].T).numpy()
        old_sigma = (old_L[row] @ old_L[row].T).numpy()
        c = np.sum((sigma - old_sigma) ** 2)
        if c > eps_cov:
            active += 1
            eta = np.sqrt(c / eps_cov) - 1.0
            expected = (sigma + eta * old_sigma) / (1.0 + eta)
        else:
            expected = sigma
        got = (res.scale_tril[row] @ res.scale_tril[row].T).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
        # Mean part: Mahalanobis distance (no factor 1/2).
        diff = (loc[row] - old_loc[row]).numpy()
        maha = diff @ np.linalg.solve(old_sigma, diff)
        expected_loc = old_loc[row].numpy() + diff * min(1.0, np.sqrt(eps_mean / maha))
        np.testing.assert_allclose(res.loc[row].numpy(), expected_loc, rtol=1e-12, atol=1e-12)
    assert 0 < active < 16
    assert torch.equal(res.scale_tril, torch.tril(res.scale_tril))


@pytest.mark.parametrize("scale_prec", [True, False])
def test_w2_matches_scipy_sqrtm_closed_form(scale_prec):
    loc, L, old_loc, old_L = random_problem((16,), 4, seed=2)
    eps_mean, eps_cov = 0.1, 0.01
    res = W2Projection(eps_mean, eps_cov, scale_prec=scale_prec)(loc, L, old_loc, old_L)
    active = 0
    for row in range(16):
        sigma = (L[row] @ L[row].T).numpy()
        old_sigma = (old_L[row] @ old_L[row].T).numpy()
        root, old_root = np_sqrtm(sigma), np_sqrtm(old_sigma)
        if scale_prec:
            c = np.trace(np.linalg.solve(old_sigma, sigma)) + 4 - 2 * np.trace(np.linalg.solve(old_root, root))
        else:
            c = np.trace(sigma + old_sigma - 2 * old_root @ root)
        if c > eps_cov:
            active += 1
            eta = np.sqrt(c / eps_cov) - 1.0
            new_root = (root + eta * old_root) / (1.0 + eta)
            expected = new_root @ new_root
        else:
            expected = sigma
        got = (res.scale_tril[row] @ res.scale_tril[row].T).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-11)
        diff = (loc[row] - old_loc[row]).numpy()
        dist = diff @ np.linalg.solve(old_sigma, diff) if scale_prec else diff @ diff
        expected_loc = old_loc[row].numpy() + diff * min(1.0, np.sqrt(eps_mean / dist))
        np.testing.assert_allclose(res.loc[row].numpy(), expected_loc, rtol=1e-12, atol=1e-12)
    assert 0 < active < 16


@pytest.mark.parametrize("cls", [FrobeniusProjection, W2Projection])
@pytest.mark.parametrize("diagonal", [False, True])
def test_bounds_hold_with_equality(cls, diagonal):
    loc, L, old_loc, old_L = random_problem((32,), 6, seed=3)
    if diagonal:
        L, old_L = torch.diagonal(L, dim1=-2, dim2=-1), torch.diagonal(old_L, dim1=-2, dim2=-1)
    proj = cls(0.1, 0.01, diagonal=diagonal)
    res = proj(loc, L, old_loc, old_L)
    d_mean, d_cov = proj.distance(loc, L, old_loc, old_L)
    a_mean, a_cov = proj.distance(res.loc, res.scale_tril, old_loc, old_L)
    for before, after, eps in ((d_mean, a_mean, 0.1), (d_cov, a_cov, 0.01)):
        active = before > eps
        assert active.any() and (~active).any()
        torch.testing.assert_close(after[active], torch.full_like(after[active], eps), rtol=1e-9, atol=0)
        torch.testing.assert_close(after[~active], before[~active], rtol=1e-12, atol=1e-14)
    assert float(res.diagnostics["max_violation"]) < 1e-8


@pytest.mark.parametrize("cls", [KLProjection, FrobeniusProjection, W2Projection])
def test_diagonal_matches_full_on_diagonal_inputs(cls):
    gen = torch.Generator().manual_seed(4)
    std = torch.rand(16, 5, generator=gen, dtype=F64) + 0.3
    old_std = torch.rand(16, 5, generator=gen, dtype=F64) + 0.3
    loc, old_loc = torch.randn(2, 16, 5, generator=gen, dtype=F64)
    full = cls(0.1, 0.02)(loc, torch.diag_embed(std), old_loc, torch.diag_embed(old_std))
    diag = cls(0.1, 0.02, diagonal=True)(loc, std, old_loc, old_std)
    torch.testing.assert_close(full.loc, diag.loc)
    torch.testing.assert_close(full.scale_tril, torch.diag_embed(diag.scale_tril), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("cls", [FrobeniusProjection, W2Projection])
def test_gradcheck(cls):
    loc, L, old_loc, old_L = random_problem((4,), 3, size=0.4, seed=5)
    d_mean, d_cov = cls(1.0, 1.0).distance(loc, L, old_loc, old_L)
    # Bounds between the 2nd and 3rd smallest distances: two rows active, two inactive.
    eps_mean, eps_cov = (float(d.sort().values[1:3].mean()) for d in (d_mean, d_cov))
    proj = cls(eps_mean, eps_cov)
    inputs = [x.clone().requires_grad_(True) for x in (loc, L, old_loc, old_L)]

    def fn(*args):
        res = proj(*args)
        return res.loc, res.scale_tril

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-7, rtol=1e-5)


def test_sqrtm_gradient_is_finite_and_correct_for_repeated_eigenvalues():
    # Sigma = L L^T with L = I has a fully repeated spectrum; eigh's own backward divides by 0.
    L = torch.eye(3, dtype=F64).requires_grad_(True)
    root = sqrtm_spd(L @ L.mT)
    weight = torch.randn(3, 3, dtype=F64, generator=torch.Generator().manual_seed(6))
    (grad,) = torch.autograd.grad((root * weight).sum(), L)
    assert torch.isfinite(grad).all()
    # d sqrt(L L^T) at L = I in direction E is sym(E) (S dS + dS S = E + E^T), so the
    # gradient of <W, S> is sym(W) (autograd carries it through L L^T).
    torch.testing.assert_close(grad, 0.5 * (weight + weight.mT))
    gen = torch.Generator().manual_seed(7)
    L2 = random_scale_tril((2,), 4, generator=gen).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: sqrtm_spd(x @ x.mT), (L2,))


def test_distance_helpers_against_numpy():
    _, L, _, old_L = random_problem((), 4, seed=8)
    sigma, old_sigma = (L @ L.T).numpy(), (old_L @ old_L.T).numpy()
    assert float(frobenius_cov_distance(L, old_L)) == pytest.approx(np.sum((sigma - old_sigma) ** 2))
    root, old_root = np_sqrtm(sigma), np_sqrtm(old_sigma)
    assert float(w2_cov_distance(L, old_L, scale_prec=False)) == pytest.approx(
        np.trace(sigma + old_sigma - 2 * old_root @ root), rel=1e-10
    )
    assert float(w2_cov_distance(L, old_L, scale_prec=True)) == pytest.approx(
        np.trace(np.linalg.solve(old_sigma, sigma)) + 4 - 2 * np.trace(np.linalg.solve(old_root, root)),
        rel=1e-9,
    )
    torch.testing.assert_close(sqrtm_spd(L @ L.T), torch.from_numpy(root), rtol=1e-10, atol=1e-12)
