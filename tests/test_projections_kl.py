"""KL projection: bounds, optimality against SciPy, gradients, shapes and errors."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import scipy.optimize
import torch

from tests.test_projections_helpers import (
    np_kl_cov,
    np_kl_projected_sigma,
    random_problem,
)
from torchrl_tce.projections import KLProjection, kl_cov, kl_mean, solve_kl_eta
from torchrl_tce.projections.kl import kl_projected_scale_tril
from torchrl_tce.projections.kl_solver import kl_dual_terms, kl_eta_full

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_thread")


# ----------------------------------------------------------------------------- bounds


@pytest.mark.parametrize("n", [1, 4, 20])
def test_bounds_hold_with_equality_when_violated(n):
    loc, L, old_loc, old_L = random_problem((64,), n, size=0.3, seed=n)
    eps_mean, eps_cov = 0.05, 0.01
    proj = KLProjection(eps_mean, eps_cov)
    res = proj(loc, L, old_loc, old_L)
    m_before, c_before = kl_mean(loc, old_loc, old_L), kl_cov(L, old_L)
    m_after, c_after = kl_mean(res.loc, old_loc, old_L), kl_cov(res.scale_tril, old_L)
    mv, cv = m_before > eps_mean, c_before > eps_cov
    assert mv.any() and (~mv).any() and cv.any() and (~cv).any()
    torch.testing.assert_close(m_after[mv], torch.full_like(m_after[mv], eps_mean), rtol=1e-10, atol=0)
    # Accuracy is about machine eps x cond(Sigma_o^-1 Sigma); some rows here reach cond 1e8.
    torch.testing.assert_close(c_after[cv], torch.full_like(c_after[cv], eps_cov), rtol=1e-6, atol=0)
    # Rows inside the trust region are returned exactly.
    assert torch.equal(res.loc[~mv], loc[~mv])
    assert torch.equal(res.scale_tril[~cv], L[~cv])
    diag = res.diagnostics
    assert float(diag["frac_cov_projected"]) == pytest.approx(float(cv.double().mean()))
    assert float(diag["kl_cov_before"]) == pytest.approx(float(c_before.mean()), rel=1e-12)
    assert float(diag["kl_cov_after"]) == pytest.approx(float(c_after.mean()), rel=1e-10)
    assert float(diag["max_violation"]) < 1e-6
    assert 1 <= float(diag["solver_iterations"]) <= 10


@pytest.mark.parametrize("diagonal", [False, True])
def test_float32_bounds(diagonal):
    loc, L, old_loc, old_L = random_problem((32,), 10, size=0.2, seed=5, dtype=torch.float32)
    if diagonal:
        L, old_L = torch.diagonal(L, dim1=-2, dim2=-1), torch.diagonal(old_L, dim1=-2, dim2=-1)
    proj = KLProjection(0.05, 0.005, diagonal=diagonal)
    res = proj(loc, L, old_loc, old_L)
    assert res.loc.dtype == torch.float32 and res.scale_tril.dtype == torch.float32
    c_after = kl_cov(res.scale_tril.double(), old_L.double(), diagonal=diagonal)
    violated = kl_cov(L.double(), old_L.double(), diagonal=diagonal) > 0.005
    assert violated.any()
    torch.testing.assert_close(
        c_after[violated], torch.full_like(c_after[violated], 0.005), rtol=2e-3, atol=0
    )


# ----------------------------------------------------------------------------- optimality


def _scipy_eta(sigma, old_sigma, eps):
    """Root of KL(Sigma~(eta) || Sigma_o) = eps with explicit inverses and Brent's method."""

    def gap(eta):
        return np_kl_cov(np_kl_projected_sigma(sigma, old_sigma, eta), old_sigma) - eps

    hi = 1.0
    while gap(hi) > 0:
        hi *= 4.0
    return scipy.optimize.brentq(gap, 0.0, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps)


@pytest.mark.parametrize("seed", range(4))
def test_eta_and_covariance_match_scipy_root_and_dual_minimiser(seed):
    n = 2 + seed
    _, L, _, old_L = random_problem((3,), n, size=0.5, seed=10 + seed, mixed=False)
    eps = 0.01
    proj = KLProjection(1.0, eps, rtol=1e-13)
    res = proj(torch.zeros(3, n, dtype=F64), L, torch.zeros(3, n, dtype=F64), old_L)
    for row in range(3):
        sigma = (L[row] @ L[row].T).numpy()
        old_sigma = (old_L[row] @ old_L[row].T).numpy()
        assert np_kl_cov(sigma, old_sigma) > eps
        eta = _scipy_eta(sigma, old_sigma, eps)

        # Independent check of the dual: minimise G(eta) from the design notes.
        def dual(e, sigma=sigma, old_sigma=old_sigma):
            proj_sigma = np_kl_projected_sigma(sigma, old_sigma, e)
            return (
                e * eps
                - 0.5 * e * np.linalg.slogdet(old_sigma)[1]
                + 0.5 * (e + 1.0) * np.linalg.slogdet(proj_sigma)[1]
            )

        dual_min = scipy.optimize.minimize_scalar(
            dual, bounds=(0.0, 10 * eta + 10), method="bounded", options={"xatol": 1e-12}
        )
        assert dual_min.x == pytest.approx(eta, rel=1e-4)
        expected = np_kl_projected_sigma(sigma, old_sigma, eta)
        got = (res.scale_tril[row] @ res.scale_tril[row].T).numpy()
        np.testing.assert_allclose(got, expected, rtol=1e-8, atol=1e-10)


def test_projection_solves_the_primalrandom_problem():
    """SLSQP on the primal: min KL(S || Sigma) s.t. KL(S || Sigma_o) <= eps, n = 2."""
    _, L, _, old_L = random_problem((), 2, size=0.6, seed=21)
    eps = 0.02
    sigma, old_sigma = (L @ L.T).numpy(), (old_L @ old_L.T).numpy()
    res = KLProjection(1.0, eps)(torch.zeros(2, dtype=F64), L, torch.zeros(2, dtype=F64), old_L)
    ours = (res.scale_tril @ res.scale_tril.T).numpy()

    def unpack(x):
        chol = np.array([[np.exp(x[0]), 0.0], [x[1], np.exp(x[2])]])
        return chol @ chol.T

    best = None
    for start in (old_L, L):
        s = start.numpy()
        x0 = np.array([np.log(s[0, 0]), s[1, 0], np.log(s[1, 1])])
        out = scipy.optimize.minimize(
            lambda x: np_kl_cov(unpack(x), sigma),
            x0,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": lambda x: eps - np_kl_cov(unpack(x), old_sigma)}],
            options={"ftol": 1e-14, "maxiter": 500},
        )
        if best is None or out.fun < best.fun:
            best = out
    assert np_kl_cov(ours, old_sigma) <= eps * (1 + 1e-9)
    assert np_kl_cov(ours, sigma) <= best.fun + 1e-9
    np.testing.assert_allclose(ours, unpack(best.x), rtol=1e-4, atol=1e-6)


def test_solver_handles_extreme_violations_in_a_handful_of_iterations():
    lam = torch.tensor(
        [[1e-6, 1.0, 1e6], [1.0 + 1e-3, 1.0, 1.0], [50.0, 50.0, 50.0], [1e-8, 1e-8, 2.0]],
        dtype=F64,
    )
    for eps in (1e-4, 5e-4, 0.1):
        sol = solve_kl_eta(lam, eps, rtol=1e-12)
        f, _ = kl_dual_terms(lam, sol.eta)
        f0, _ = kl_dual_terms(lam, torch.zeros(4, dtype=F64))
        active = f0 > eps
        torch.testing.assert_close(f[active], torch.full_like(f[active], eps), rtol=1e-10, atol=0)
        assert torch.all(sol.eta[~active] == 0)
        assert sol.iterations <= 12


# ----------------------------------------------------------------------------- gradients


def _gradcheck_inputs(n=3, batch=(4,), seed=30):
    loc, L, old_loc, old_L = random_problem(batch, n, size=0.4, mean_size=0.4, seed=seed)
    return [x.clone().requires_grad_(True) for x in (loc, L, old_loc, old_L)]


def test_gradcheck_full_projection_all_inputs():
    inputs = _gradcheck_inputs()
    proj = KLProjection(0.05, 0.02, rtol=1e-14)
    with torch.no_grad():
        cov_before = kl_cov(inputs[1], inputs[3])
        mean_before = kl_mean(inputs[0], inputs[2], inputs[3])
    # The test is only meaningful with both active and inactive rows, away from the boundary.
    assert (cov_before > 0.03).any() and (cov_before < 0.015).any()
    assert (mean_before > 0.06).any() and (mean_before < 0.04).any()

    def fn(loc, L, old_loc, old_L):
        res = proj(loc, L, old_loc, old_L)
        return res.loc, res.scale_tril

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-7, rtol=1e-5)


def test_gradcheck_diagonal_and_shared_covariance():
    gen = torch.Generator().manual_seed(31)
    std = (torch.rand(4, 3, generator=gen, dtype=F64) + 0.5).requires_grad_(True)
    old_std = (torch.rand(4, 3, generator=gen, dtype=F64) + 0.5).requires_grad_(True)
    loc = torch.randn(4, 3, generator=gen, dtype=F64, requires_grad=True)
    old_loc = torch.randn(4, 3, generator=gen, dtype=F64, requires_grad=True)
    diag = KLProjection(0.05, 0.02, diagonal=True, rtol=1e-14)
    assert (kl_cov(std, old_std, diagonal=True) > 0.03).any()

    def fn_diag(*args):
        res = diag(*args)
        return res.loc, res.scale_tril

    assert torch.autograd.gradcheck(fn_diag, (loc, std, old_loc, old_std), eps=1e-6, atol=1e-7)

    _, L, _, old_L = random_problem((), 3, size=0.4, seed=32)
    L, old_L = L.requires_grad_(True), old_L.requires_grad_(True)
    full = KLProjection(0.05, 0.02, rtol=1e-14)
    assert float(kl_cov(L.detach(), old_L.detach())) > 0.03

    def fn_shared(*args):
        res = full(*args)
        return res.loc, res.scale_tril

    assert torch.autograd.gradcheck(fn_shared, (loc, L, old_loc, old_L), eps=1e-6, atol=1e-7)


def _reference_eta(L, old_L, eps, newton_steps=3):
    """eta by bisection (no grad), then Newton steps differentiated by autograd (explicit inverses)."""
    sigma, old_sigma = L @ L.mT, old_L @ old_L.mT
    prec, old_prec = torch.linalg.inv(sigma), torch.linalg.inv(old_sigma)
    n = L.shape[-1]

    def f(eta):
        proj_sigma = (1.0 + eta) * torch.linalg.inv(prec + eta * old_prec)
        return 0.5 * (
            torch.trace(old_prec @ proj_sigma) - n + torch.logdet(old_sigma) - torch.logdet(proj_sigma)
        )

    with torch.no_grad():
        lo, hi = 0.0, 1.0
        while f(torch.tensor(hi, dtype=F64)) > eps:
            hi *= 2.0
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if f(torch.tensor(mid, dtype=F64)) > eps else (lo, mid)
    eta = torch.tensor(0.5 * (lo + hi), dtype=F64, requires_grad=True)
    for _ in range(newton_steps):
        value = f(eta)
        (slope,) = torch.autograd.grad(value, eta, create_graph=True)
        eta = eta - (value - eps) / slope
    return eta


def test_implicit_gradient_of_eta_matches_differentiating_the_full_computation():
    _, L, _, old_L = random_problem((), 4, size=0.4, seed=40)
    eps = 0.01
    L, old_L = L.requires_grad_(True), old_L.requires_grad_(True)
    ref = _reference_eta(torch.tril(L), torch.tril(old_L), eps)
    ref_grads = torch.autograd.grad(ref, (L, old_L))
    K = torch.linalg.solve_triangular(torch.tril(old_L), torch.tril(L), upper=False)
    eta, _, _ = kl_eta_full(K[None], eps, rtol=1e-14)
    grads = torch.autograd.grad(eta.sum(), (L, old_L))
    assert float(eta.detach()) == pytest.approx(float(ref.detach()), rel=1e-10)
    for got, expected in zip(grads, ref_grads):
        assert float(expected.abs().max()) > 1e-3
        torch.testing.assert_close(got, expected, rtol=1e-7, atol=1e-10)


def test_identity_gradient_inside_the_trust_region():
    loc, L, old_loc, old_L = random_problem((5,), 4, size=0.01, mean_size=0.01, seed=50)
    loc, L = loc.requires_grad_(True), L.requires_grad_(True)
    res = KLProjection(0.5, 0.5)(loc, L, old_loc, old_L)
    assert float(res.diagnostics["frac_cov_projected"]) == 0.0
    assert float(res.diagnostics["frac_mean_projected"]) == 0.0
    w_loc, w_L = torch.randn_like(loc), torch.randn_like(L)
    g_loc, g_L = torch.autograd.grad((res.loc * w_loc).sum() + (res.scale_tril * w_L).sum(), (loc, L))
    assert torch.equal(g_loc, w_loc)
    assert torch.equal(g_L, torch.tril(w_L))


def test_projected_factor_formula_against_explicit_inverse():
    _, L, _, old_L = random_problem((6,), 5, cond=1e3, size=0.5, seed=60)
    K = torch.linalg.solve_triangular(old_L, L, upper=False)
    eta = torch.rand(6, dtype=F64) * 10
    got = kl_projected_scale_tril(L, K, eta)
    sigma, old_sigma = L @ L.mT, old_L @ old_L.mT
    expected = (1 + eta)[:, None, None] * torch.linalg.inv(
        torch.linalg.inv(sigma) + eta[:, None, None] * torch.linalg.inv(old_sigma)
    )
    torch.testing.assert_close(got @ got.mT, expected, rtol=1e-8, atol=1e-10)
    assert torch.equal(got, torch.tril(got)) and bool((torch.diagonal(got, dim1=-2, dim2=-1) > 0).all())


# ----------------------------------------------------------------------------- shapes


def test_shared_covariance_is_projected_once_and_matches_contextual():
    loc, _, old_loc, _ = random_problem((8,), 4, seed=70)
    _, L, _, old_L = random_problem((), 4, size=0.4, seed=71)
    proj = KLProjection(0.05, 0.01)
    shared = proj(loc, L, old_loc, old_L)
    assert shared.scale_tril.shape == (4, 4)
    contextual = proj(loc, L.expand(8, 4, 4), old_loc, old_L.expand(8, 4, 4))
    torch.testing.assert_close(shared.loc, contextual.loc)
    torch.testing.assert_close(contextual.scale_tril, shared.scale_tril.expand(8, 4, 4))
    assert float(kl_cov(shared.scale_tril, old_L)) == pytest.approx(0.01, rel=1e-8)


def test_arbitrary_leading_batch_dims():
    loc, L, old_loc, old_L = random_problem((2, 3), 4, size=0.4, seed=80)
    proj = KLProjection(0.05, 0.01)
    res = proj(loc, L, old_loc, old_L)
    assert res.loc.shape == (2, 3, 4) and res.scale_tril.shape == (2, 3, 4, 4)
    flat = proj(loc.reshape(6, 4), L.reshape(6, 4, 4), old_loc.reshape(6, 4), old_L.reshape(6, 4, 4))
    torch.testing.assert_close(res.scale_tril.reshape(6, 4, 4), flat.scale_tril)
    torch.testing.assert_close(res.loc.reshape(6, 4), flat.loc)


def test_upper_triangle_is_ignored():
    loc, L, old_loc, old_L = random_problem((4,), 3, size=0.4, seed=81)
    noise = torch.triu(torch.randn(4, 3, 3, dtype=F64), diagonal=1)
    proj = KLProjection(0.05, 0.01)
    clean = proj(loc, L, old_loc, old_L)
    dirty = proj(loc, L + noise, old_loc, old_L + noise)
    torch.testing.assert_close(clean.scale_tril, dirty.scale_tril)


# ----------------------------------------------------------------------------- errors


def test_clear_errors_for_bad_arguments():
    loc, L, old_loc, old_L = random_problem((4,), 3, seed=90)
    for eps_mean, eps_cov, name in [(0.0, 0.1, "eps_mean"), (0.1, -1.0, "eps_cov"), (float("nan"), 0.1, "eps_mean")]:
        with pytest.raises(ValueError, match=name):
            KLProjection(eps_mean, eps_cov)
    proj = KLProjection(0.1, 0.1)
    with pytest.raises(ValueError, match="old_loc"):
        proj(loc, L, old_loc[:2], old_L)
    with pytest.raises(ValueError, match="scale_tril"):
        proj(loc, L[..., :2, :2], old_loc, old_L[..., :2, :2])
    with pytest.raises(ValueError, match="old_scale_tril"):
        proj(loc, L, old_loc, old_L[:2])
    with pytest.raises(ValueError, match="broadcast"):
        proj(loc, L[:3], old_loc, old_L[:3])
    bad = loc.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="loc contains NaN"):
        proj(bad, L, old_loc, old_L)
    bad_L = old_L.clone()
    bad_L[1, 2, 0] = float("inf")
    with pytest.raises(ValueError, match="old_scale_tril contains NaN or Inf"):
        proj(loc, L, old_loc, bad_L)
    with pytest.raises(TypeError, match="dtype"):
        proj(loc.float(), L, old_loc, old_L)
    with pytest.raises(ValueError, match="positive diagonal"):
        proj(loc, -L, old_loc, old_L)
    with pytest.raises(ValueError, match="max_iter"):
        KLProjection(0.1, 0.1, max_iter=0)


# ----------------------------------------------------------------------------- code paths


def _reference_projection(K, L, eps):
    """Autograd-only path: IFT eta attached to K, then the Cholesky/QR formula."""
    from torchrl_tce.projections.kl_solver import kl_eta_attach, whitened_eigenvalues

    with torch.no_grad():
        sol = solve_kl_eta(whitened_eigenvalues(K), eps, rtol=1e-14)
    eta = kl_eta_attach(K, sol.eta, sol.fprime)
    return kl_projected_scale_tril(L, K, eta)


def test_fused_path_matches_autograd_path_values_and_gradients():
    from torchrl_tce.projections.kl_fused import kl_cov_projection_fused
    from torchrl_tce.projections.kl_solver import whitened_eigenvalues

    _, L, _, old_L = random_problem((6,), 7, size=0.4, seed=100, mixed=False)
    eps = 0.01
    L, old_L = L.requires_grad_(True), old_L.requires_grad_(True)
    K = torch.linalg.solve_triangular(old_L, torch.tril(L), upper=False)
    with torch.no_grad():
        sol = solve_kl_eta(whitened_eigenvalues(K), eps, rtol=1e-14)
    assert bool((sol.eta > 0).all())
    fused, kl_after = kl_cov_projection_fused(torch.tril(L), old_L, sol.eta, sol.fprime)
    ref = _reference_projection(K, torch.tril(L), eps)
    torch.testing.assert_close(fused, ref, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(kl_after, kl_cov(ref.detach(), old_L.detach()), rtol=1e-9, atol=0)
    weight = torch.randn(fused.shape, dtype=F64, generator=torch.Generator().manual_seed(0))
    g_fused = torch.autograd.grad((fused * weight).sum(), (L, old_L), retain_graph=True)
    g_ref = torch.autograd.grad((ref * weight).sum(), (L, old_L))
    for a, b in zip(g_fused, g_ref):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-10)


def test_qr_fallback_path_gradcheck_and_agreement(monkeypatch):
    import torchrl_tce.projections.kl as kl_module

    inputs = _gradcheck_inputs(seed=33)
    proj = KLProjection(0.05, 0.02, rtol=1e-14)
    fast = proj(*inputs)
    monkeypatch.setattr(kl_module, "QR_FALLBACK_COND", 0.0)  # every projected row takes QR
    slow = proj(*inputs)
    torch.testing.assert_close(slow.scale_tril, fast.scale_tril, rtol=1e-10, atol=1e-12)

    def fn(loc, L, old_loc, old_L):
        res = proj(loc, L, old_loc, old_L)
        return res.loc, res.scale_tril

    assert torch.autograd.gradcheck(fn, inputs, eps=1e-6, atol=1e-7, rtol=1e-5)


def test_mixed_cholesky_and_qr_rows(monkeypatch):
    import torchrl_tce.projections.kl as kl_module
    from torchrl_tce.projections.kl_solver import whitened_eigenvalues

    loc, L, old_loc, old_L = random_problem((8,), 5, size=0.4, seed=34, mixed=False)
    proj = KLProjection(0.05, 0.02, rtol=1e-14)
    fast = proj(loc, L, old_loc, old_L)
    K = torch.linalg.solve_triangular(old_L, L, upper=False)
    lam = whitened_eigenvalues(K)
    sol = solve_kl_eta(lam, 0.02, rtol=1e-14)
    cond_m = (1 + sol.eta * lam[:, -1]) / (1 + sol.eta * lam[:, 0])
    monkeypatch.setattr(kl_module, "QR_FALLBACK_COND", float(cond_m.median()))
    mixed = proj(loc, L, old_loc, old_L)
    torch.testing.assert_close(mixed.scale_tril, fast.scale_tril, rtol=1e-10, atol=1e-12)


def test_thread_parallel_lapack_calls_match_serial():
    from torchrl_tce.projections._parallel import MIN_ROWS, batch_parallel

    loc, L, old_loc, old_L = random_problem((2 * MIN_ROWS + 3,), 6, size=0.4, seed=110)
    previous = torch.get_num_threads()
    results = []
    try:
        for threads, pool in ((1, False), (3, True), (3, False)):
            proj = KLProjection(0.05, 0.01, cpu_thread_pool=pool)
            torch.set_num_threads(threads)
            L_in = L.clone().requires_grad_(True)
            old_in = old_L.clone().requires_grad_(True)
            res = proj(loc, L_in, old_loc, old_in)
            grads = torch.autograd.grad(res.scale_tril.square().sum(), (L_in, old_in))
            results.append((res.scale_tril.detach(), *grads))
        gram = L @ L.mT
        torch.set_num_threads(3)
        torch.testing.assert_close(batch_parallel(torch.linalg.eigvalsh, gram), torch.linalg.eigvalsh(gram))
    finally:
        torch.set_num_threads(previous)
    for serial, parallel, unpooled in zip(*results):
        torch.testing.assert_close(parallel, serial, rtol=1e-12, atol=1e-13)
        torch.testing.assert_close(unpooled, serial, rtol=1e-12, atol=1e-13)


def test_pool_threads_run_single_threaded_and_do_not_nest():
    import torchrl_tce.projections._parallel as parallel_module

    previous = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        workers = parallel_module.parallel_workers(256, torch.device("cpu"))
        pool = parallel_module._pool()
        inside = pool.submit(
            lambda: (torch.get_num_threads(), parallel_module.parallel_workers(256, torch.device("cpu")))
        ).result()
        caller_threads = torch.get_num_threads()
    finally:
        torch.set_num_threads(previous)
    if sys.platform == "linux":  # the OpenMP / MKL runtimes are found through /proc
        assert parallel_module._POOL_SINGLE_THREADED
    if parallel_module._POOL_SINGLE_THREADED:
        assert workers == 2 and inside == (1, 1)
    else:
        assert workers == 1
    assert caller_threads == 2  # the workers' settings are their own
    assert parallel_module.parallel_workers(256, torch.device("meta")) == 1
    assert parallel_module.parallel_workers(parallel_module.MIN_ROWS - 1, torch.device("cpu")) == 1


@pytest.mark.parametrize("need_old_grad", [False, True])
def test_fused_blocks_match_one_block(monkeypatch, need_old_grad):
    import torchrl_tce.projections.kl_fused as fused_module
    from torchrl_tce.projections.kl_solver import whitened_eigenvalues

    _, L, _, old_L = random_problem((11,), 6, size=0.4, seed=120, mixed=False)
    L = torch.tril(L)
    K = torch.linalg.solve_triangular(old_L, L, upper=False)
    sol = solve_kl_eta(whitened_eigenvalues(K), 0.01, rtol=1e-14)
    weight = torch.randn(L.shape, dtype=F64, generator=torch.Generator().manual_seed(3))
    results = []
    for block_bytes in (1 << 30, 3 * 6 * 6 * 8):  # one block; blocks of 3 rows (last one 2)
        monkeypatch.setattr(fused_module, "BLOCK_BYTES", block_bytes)
        L_in = L.clone().requires_grad_(True)
        old_in = old_L.clone().requires_grad_(need_old_grad)
        out, kl_after = fused_module.kl_cov_projection_fused(L_in, old_in, sol.eta, sol.fprime)
        inputs = (L_in, old_in) if need_old_grad else (L_in,)
        grads = torch.autograd.grad((out * weight).sum(), inputs)
        results.append((out.detach(), kl_after, *grads))
    assert fused_module.row_block_size(11, 6, F64, torch.device("cpu")) == 3
    for one, blocked in zip(*results):
        torch.testing.assert_close(blocked, one, rtol=1e-13, atol=1e-14)
