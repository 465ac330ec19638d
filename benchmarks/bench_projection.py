"""Benchmark of the batched KL projection against a per-sample NumPy/SciPy solve.

Times forward + backward of :class:`torchrl_tce.projections.KLProjection` (backward of a
scalar loss through the projected ``loc`` and ``scale_tril``) for a batch of 256 full
covariances of dimension 63 (the box-pushing policy size), with all rows or about half of the
rows violating the covariance bound, in float64 and float32, and for a shared
(non-contextual) covariance; the first case is repeated with the eigenvalue thread pool of
:mod:`torchrl_tce.projections._parallel` switched on (``cpu_thread_pool=True``, off by
default), the figure that justifies keeping that option. In the same run it times per-sample SciPy solves of the same
problems (forward only):

- ``scipy-matrix``: per row, Brent's method on ``KL(Sigma~(eta) || Sigma_o) = eps`` with
  every evaluation done on explicit matrices (Cholesky solves and log-determinants), then the
  Cholesky factor of the projected covariance (what a straightforward per-sample solver does);
- ``scipy-eig``: per row, the generalized eigenvalues of ``(Sigma, Sigma_o)`` once, Brent's
  method on the scalar dual derivative, then the projected factor (a strong per-sample
  baseline using the same eigenvalue reduction as the batched solver).

The baseline's projected covariances are compared with the batched ones and the largest
relative difference is printed.

Run: ``python benchmarks/bench_projection.py [--threads 2] [--repeats 20]`` (``--threads`` sets
PyTorch's intra-op threads; the SciPy baseline runs with single-threaded OpenBLAS).
"""

from __future__ import annotations

import os

# The per-sample baseline works on 63 x 63 matrices, where BLAS threading only adds overhead
# (and stalls badly on a shared machine): run NumPy/SciPy's OpenBLAS single-threaded.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.optimize  # noqa: E402
import torch  # noqa: E402

from torchrl_tce.projections import KLProjection, kl_cov, kl_mean  # noqa: E402

BATCH, DIM = 256, 63
EPS_MEAN, EPS_COV = 0.05, 5e-4  # box-pushing bounds


def make_problem(batch: int, dim: int, seed: int = 0):
    """Old policy: random SPD covariances (condition number ~1e2); new: a perturbation of it."""
    gen = torch.Generator().manual_seed(seed)
    q, _ = torch.linalg.qr(torch.randn(batch, dim, dim, generator=gen, dtype=torch.float64))
    eig = torch.logspace(0.0, -2.0, dim, dtype=torch.float64)
    old_sigma = (q * eig) @ q.mT
    old_L = torch.linalg.cholesky(0.5 * (old_sigma + old_sigma.mT))
    size = 0.02 * torch.rand(batch, 1, 1, generator=gen, dtype=torch.float64) + 0.002
    factor = torch.eye(dim, dtype=torch.float64) + size * torch.randn(
        batch, dim, dim, generator=gen, dtype=torch.float64
    )
    L = old_L @ torch.tril(factor)
    old_loc = torch.randn(batch, dim, generator=gen, dtype=torch.float64)
    loc = old_loc + 0.05 * torch.randn(batch, dim, generator=gen, dtype=torch.float64)
    return loc, L, old_loc, old_L


def time_it(fn, repeats: int) -> tuple[float, float]:
    """(median, minimum) wall time in milliseconds (after two warm-up calls).

    The minimum is the better estimate of the uncontended cost on a shared machine.
    """
    fn()
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def torch_fwd_bwd(proj: KLProjection, inputs, dtype: torch.dtype, repeats: int):
    loc, L, old_loc, old_L = (x.to(dtype) for x in inputs)
    loc = loc.clone().requires_grad_(True)
    L = L.clone().requires_grad_(True)
    gen = torch.Generator().manual_seed(1)
    w_loc = torch.randn(loc.shape, generator=gen, dtype=torch.float64).to(dtype)
    w_L = torch.randn(L.shape, generator=gen, dtype=torch.float64).to(dtype)
    diagnostics = {}

    def fwd_bwd():
        res = proj(loc, L, old_loc, old_L)
        loss = (res.loc * w_loc).sum() + (res.scale_tril * w_L).sum()
        loss.backward()
        diagnostics.update(res.diagnostics)
        loc.grad = None
        L.grad = None

    def fwd():
        with torch.no_grad():
            proj(loc, L, old_loc, old_L)

    return time_it(fwd_bwd, repeats), time_it(fwd, repeats), diagnostics


# ----------------------------------------------------------------------------- baselines


def _np_kl_cov(sigma, old_cho, old_logdet, n):
    _, logdet = np.linalg.slogdet(sigma)
    return 0.5 * (np.trace(scipy.linalg.cho_solve(old_cho, sigma)) - n + old_logdet - logdet)


def _mean_row(mu, old_mu, old_cho, eps_mean):
    diff = mu - old_mu
    m = 0.5 * diff @ scipy.linalg.cho_solve(old_cho, diff)
    return old_mu + diff * np.sqrt(eps_mean / m) if m > eps_mean else mu


def scipy_matrix_row(mu, L, old_mu, old_L, eps_mean, eps_cov):
    n = L.shape[0]
    sigma, old_sigma = L @ L.T, old_L @ old_L.T
    old_cho = scipy.linalg.cho_factor(old_sigma, lower=True)
    old_logdet = 2.0 * np.log(np.diag(old_L)).sum()
    mu_proj = _mean_row(mu, old_mu, old_cho, eps_mean)
    if _np_kl_cov(sigma, old_cho, old_logdet, n) <= eps_cov:
        return mu_proj, L
    prec = scipy.linalg.cho_solve(scipy.linalg.cho_factor(sigma, lower=True), np.eye(n))
    old_prec = scipy.linalg.cho_solve(old_cho, np.eye(n))

    def projected(eta):
        cho = scipy.linalg.cho_factor(prec + eta * old_prec, lower=True)
        return (1.0 + eta) * scipy.linalg.cho_solve(cho, np.eye(n))

    def gap(eta):
        return _np_kl_cov(projected(eta), old_cho, old_logdet, n) - eps_cov

    hi = 1.0
    while gap(hi) > 0:
        hi *= 4.0
    eta = scipy.optimize.brentq(gap, 0.0, hi, xtol=1e-14, rtol=1e-12)
    return mu_proj, np.linalg.cholesky(projected(eta))


def scipy_eig_row(mu, L, old_mu, old_L, eps_mean, eps_cov):
    sigma, old_sigma = L @ L.T, old_L @ old_L.T
    old_cho = scipy.linalg.cho_factor(old_sigma, lower=True)
    mu_proj = _mean_row(mu, old_mu, old_cho, eps_mean)
    lam = scipy.linalg.eigh(sigma, old_sigma, eigvals_only=True)

    def f(eta):
        d = (lam - 1.0) / (1.0 + eta * lam)
        return 0.5 * np.sum(d - np.log1p(d))

    if f(0.0) <= eps_cov:
        return mu_proj, L
    hi = 1.0
    while f(hi) > eps_cov:
        hi *= 4.0
    eta = scipy.optimize.brentq(lambda e: f(e) - eps_cov, 0.0, hi, xtol=1e-14, rtol=1e-12)
    prec = np.linalg.inv(sigma) + eta * np.linalg.inv(old_sigma)
    return mu_proj, np.linalg.cholesky((1.0 + eta) * np.linalg.inv(prec))


def run_baseline(row_fn, inputs, eps_mean, eps_cov, shared: bool):
    loc, L, old_loc, old_L = (x.numpy() for x in inputs)
    start = time.perf_counter()
    if shared:
        # Shared covariance: the baseline also solves the covariance once, means per row.
        _, L_proj = row_fn(loc[0], L, old_loc[0], old_L, eps_mean, eps_cov)
        old_cho = scipy.linalg.cho_factor(old_L @ old_L.T, lower=True)
        locs = [_mean_row(loc[i], old_loc[i], old_cho, eps_mean) for i in range(loc.shape[0])]
        scales = L_proj
    else:
        rows = [row_fn(loc[i], L[i], old_loc[i], old_L[i], eps_mean, eps_cov) for i in range(loc.shape[0])]
        locs = [r[0] for r in rows]
        scales = np.stack([r[1] for r in rows])
    elapsed = 1e3 * (time.perf_counter() - start)
    return elapsed, np.stack(locs), scales


def max_rel_cov_diff(scale_a: np.ndarray, scale_b: np.ndarray) -> float:
    sig_a = scale_a @ np.swapaxes(scale_a, -1, -2)
    sig_b = scale_b @ np.swapaxes(scale_b, -1, -2)
    return float(np.max(np.abs(sig_a - sig_b)) / np.max(np.abs(sig_b)))


# ----------------------------------------------------------------------------- main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--batch", type=int, default=BATCH)
    parser.add_argument("--dim", type=int, default=DIM)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, threads={torch.get_num_threads()}, batch={args.batch}, dim={args.dim}")

    base = make_problem(args.batch, args.dim)
    kl_before = kl_cov(base[1], base[3])
    eps_all = float(kl_before.min()) * 0.5  # every row violates the covariance bound
    eps_half = float(kl_before.median())  # about half of the rows violate it
    print(
        f"KL_cov before: min {float(kl_before.min()):.2e} median {eps_half:.2e} max "
        f"{float(kl_before.max()):.2e}; KL_mean before: median "
        f"{float(kl_mean(base[0], base[2], base[3]).median()):.2e} (eps_mean {EPS_MEAN})"
    )
    print(f"eps_cov: {eps_all:.2e} (all rows violated), {eps_half:.2e} (~half); eps_mean {EPS_MEAN}")
    shared_inputs = (base[0], base[1][0], base[2], base[3][0])

    cases = [
        ("contextual, all rows violated", base, eps_all, torch.float64, torch.float64, False),
        ("  same, cpu_thread_pool=True", base, eps_all, torch.float64, torch.float64, False),
        ("contextual, ~half violated", base, eps_half, torch.float64, torch.float64, False),
        ("contextual, all rows violated", base, eps_all, torch.float32, torch.float64, False),
        ("contextual, all rows violated", base, eps_all, torch.float32, None, False),
        ("shared covariance [n, n]", shared_inputs, eps_all, torch.float64, torch.float64, True),
    ]
    header = (
        f"{'case':31s} {'dtype':7s} {'compute':7s} {'proj%':>5s} {'it':>2s} "
        f"{'fwd+bwd med/min ms':>18s} {'fwd med ms':>10s} {'scipy-mat ms':>12s} {'ratio':>6s} "
        f"{'scipy-eig ms':>12s} {'ratio':>6s} {'rel dSigma':>10s} {'max viol':>8s}"
    )
    print(header)
    print("-" * len(header))
    baseline_cache: dict[tuple[str, float, bool], tuple[float, float, np.ndarray]] = {}
    for label, inputs, eps_cov, dtype, compute, shared in cases:
        proj = KLProjection(EPS_MEAN, eps_cov, cov_compute_dtype=compute,
                            cpu_thread_pool="cpu_thread_pool" in label)
        (fb_ms, fb_min), (f_ms, _), diag = torch_fwd_bwd(proj, inputs, dtype, args.repeats)
        key = (inputs is base, eps_cov, shared)
        if key not in baseline_cache:
            mat_ms, _, mat_scale = run_baseline(scipy_matrix_row, inputs, EPS_MEAN, eps_cov, shared)
            eig_ms, _, _ = run_baseline(scipy_eig_row, inputs, EPS_MEAN, eps_cov, shared)
            baseline_cache[key] = (mat_ms, eig_ms, mat_scale)
        mat_ms, eig_ms, mat_scale = baseline_cache[key]
        with torch.no_grad():
            ours = proj(*(x.to(dtype) for x in inputs)).scale_tril.double().numpy()
        diff = max_rel_cov_diff(ours, mat_scale)
        print(
            f"{label:31s} {str(dtype)[6:]:7s} {str(compute)[6:] if compute else 'input':7s} "
            f"{100 * float(diag['frac_cov_projected']):5.0f} {int(diag['solver_iterations']):2d} "
            f"{fb_ms:10.1f} /{fb_min:6.1f} {f_ms:10.1f} {mat_ms:12.1f} {mat_ms / fb_ms:5.1f}x "
            f"{eig_ms:12.1f} {eig_ms / fb_ms:5.1f}x {diff:10.1e} {float(diag['max_violation']):8.1e}"
        )
    print(
        "ratio = per-sample SciPy forward time (one pass) / batched forward+backward median time "
        "(the baselines have no backward pass); rel dSigma = max |Sigma~_batched - "
        "Sigma~_scipy| / max |Sigma~_scipy|; max viol = largest relative excess over the bounds."
    )


if __name__ == "__main__":
    main()
