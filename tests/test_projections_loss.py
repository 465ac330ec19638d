"""Trust-region regression loss, entropy control, the factory and the identity projection."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.distributions import MultivariateNormal, kl_divergence

from tests.test_projections_helpers import np_sqrtm, random_problem, random_scale_tril
from torchrl_tce.projections import (
    EntropySchedule,
    FrobeniusProjection,
    IdentityProjection,
    KLProjection,
    W2Projection,
    entropy_projection,
    gaussian_entropy,
    make_projection,
)

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_thread")


# ----------------------------------------------------------------------------- loss


def test_kl_trust_region_loss_is_the_kl_to_the_detached_projection():
    loc, L, old_loc, old_L = random_problem((8,), 4, seed=1)
    loc, L = loc.requires_grad_(True), L.requires_grad_(True)
    proj = KLProjection(0.01, 0.005, trust_region_coef=2.5)
    res = proj(loc, L, old_loc, old_L)
    loss = proj.trust_region_loss(loc, L, res.loc, res.scale_tril)
    expected = 2.5 * kl_divergence(
        MultivariateNormal(loc, scale_tril=L),
        MultivariateNormal(res.loc.detach(), scale_tril=res.scale_tril.detach()),
    ).mean()
    torch.testing.assert_close(loss, expected)
    # Gradient w.r.t. loc: 2.5 / B * Sigma~^-1 (mu - mu~) only (the projection is detached).
    (grad_loc,) = torch.autograd.grad(loss, loc, retain_graph=True)
    sigma_proj = (res.scale_tril @ res.scale_tril.mT).detach()
    diff = (loc - res.loc).detach().unsqueeze(-1)
    torch.testing.assert_close(grad_loc, 2.5 / 8 * torch.linalg.solve(sigma_proj, diff).squeeze(-1))


def test_trust_region_loss_vanishes_inside_the_region_and_for_identity():
    loc, L, old_loc, old_L = random_problem((4,), 3, size=0.01, seed=2)
    for name in ("kl", "frobenius", "w2"):
        proj = make_projection(name, eps_mean=10.0, eps_cov=10.0)
        res = proj(loc, L, old_loc, old_L)
        assert float(proj.trust_region_loss(loc, L, res.loc, res.scale_tril)) == pytest.approx(0.0, abs=1e-12)
    ident = make_projection("none")
    assert float(ident.trust_region_loss(loc, L, old_loc, old_L)) == 0.0


def _reference_distances(name, loc, L, ref_loc, ref_L):
    """Per-row (mean part, covariance part) of the closed-form metrics from their formulas in
    NumPy (no library distance): the Mahalanobis mean part, and ``||Sigma - Sigma_r||_F^2``
    (Frobenius) or ``||S_r^-1 (S - S_r)||_F^2`` with symmetric roots ``S`` (W2, precision-scaled)."""
    mean_parts, cov_parts = [], []
    rows = (x.detach().numpy() for x in (loc, L, ref_loc, ref_L))
    for mu, factor, mu_r, factor_r in zip(*rows):
        sigma, sigma_r = factor @ factor.T, factor_r @ factor_r.T
        diff = mu - mu_r
        mean_parts.append(diff @ np.linalg.solve(sigma_r, diff))
        if name == "frobenius":
            cov_parts.append(np.sum((sigma - sigma_r) ** 2))
        else:
            root, root_r = np_sqrtm(sigma), np_sqrtm(sigma_r)
            cov_parts.append(np.sum(np.linalg.solve(root_r, root - root_r) ** 2))
    return np.array(mean_parts), np.array(cov_parts)


def _reference_trust_region_loss(name, coef, loc, L, proj_loc, proj_L):
    mean_parts, cov_parts = _reference_distances(name, loc, L, proj_loc, proj_L)
    return coef * float(np.mean(mean_parts + cov_parts))


@pytest.mark.parametrize("cls", [FrobeniusProjection, W2Projection])
def test_closed_form_losses_match_their_formulas(cls):
    loc, L, old_loc, old_L = random_problem((6,), 3, seed=3)
    proj = cls(0.01, 0.005, trust_region_coef=1.5)
    res = proj(loc, L, old_loc, old_L)
    assert float(res.diagnostics["frac_cov_projected"]) > 0  # the projection moved the policy
    expected = _reference_trust_region_loss(proj.name, 1.5, loc, L, res.loc, res.scale_tril)
    loss = proj.trust_region_loss(loc.requires_grad_(True), L, res.loc, res.scale_tril)
    assert float(loss.detach()) == pytest.approx(expected, rel=1e-9)
    assert expected > 1e-3
    # Gradient w.r.t. loc: coef / B * 2 Sigma~^-1 (mu - mu~) (the projection is detached).
    (grad_loc,) = torch.autograd.grad(loss, loc)
    sigma_proj = res.scale_tril @ res.scale_tril.mT
    diff = (loc - res.loc).detach().unsqueeze(-1)
    torch.testing.assert_close(grad_loc, 1.5 / 6 * 2 * torch.linalg.solve(sigma_proj, diff).squeeze(-1))


def test_shared_covariance_loss_counts_the_covariance_once():
    loc, _, old_loc, _ = random_problem((5,), 3, seed=4)
    _, L, _, old_L = random_problem((), 3, seed=5)
    proj = KLProjection(0.01, 0.005)
    res = proj(loc, L, old_loc, old_L)
    loss = proj.trust_region_loss(loc, L, res.loc, res.scale_tril)
    rows = proj.trust_region_loss(
        loc, L.expand(5, 3, 3), res.loc, res.scale_tril.expand(5, 3, 3)
    )
    torch.testing.assert_close(loss, rows)


# ----------------------------------------------------------------------------- entropy


def test_entropy_schedules():
    const = EntropySchedule("constant", target=-3.0)
    assert const(0) == const(10_000) == -3.0
    lin = EntropySchedule("linear", target=-10.0, initial=2.0, total_steps=40)
    assert lin(0) == 2.0 and lin(10) == pytest.approx(-1.0) and lin(40) == lin(99) == -10.0
    expo = EntropySchedule("exponential", target=-10.0, initial=2.0, total_steps=100)
    assert expo(0) == 2.0
    assert expo(100) == pytest.approx(-10.0 + 12.0 * 0.01)
    assert expo(50) == pytest.approx(-10.0 + 12.0 * 0.1)
    fixed = EntropySchedule("exponential", target=0.0, initial=1.0, decay=0.5)
    assert fixed(3) == pytest.approx(0.125)
    with pytest.raises(ValueError, match="kind"):
        EntropySchedule("cosine", target=0.0)
    with pytest.raises(ValueError, match="initial"):
        EntropySchedule("linear", target=0.0, total_steps=10)
    with pytest.raises(ValueError, match="total_steps"):
        EntropySchedule("linear", target=0.0, initial=1.0, total_steps=0)
    with pytest.raises(ValueError, match="decay"):
        EntropySchedule("exponential", target=0.0, initial=1.0, decay=1.5)


@pytest.mark.parametrize("diagonal", [False, True])
def test_entropy_projection_is_an_inequality_projection(diagonal):
    gen = torch.Generator().manual_seed(6)
    L = random_scale_tril((6,), 4, generator=gen, scale=torch.rand(()).item() + 0.1)
    L = L * torch.logspace(-1, 1, 6, dtype=F64)[:, None, None]
    scale = torch.diagonal(L, dim1=-2, dim2=-1) if diagonal else L
    bound = float(gaussian_entropy(scale, diagonal).median())
    out, mask = entropy_projection(scale, bound, diagonal)
    h_before = gaussian_entropy(scale, diagonal)
    h_after = gaussian_entropy(out, diagonal)
    assert torch.equal(mask, h_before < bound) and mask.any() and (~mask).any()
    torch.testing.assert_close(h_after[mask], torch.full_like(h_after[mask], bound))
    assert torch.equal(out[~mask], scale[~mask])
    # Only a scalar rescaling: correlations (normalised covariance) are unchanged.
    if diagonal:
        ratio = out.square() / scale.square()
        torch.testing.assert_close(ratio, ratio[..., :1].expand_as(ratio))
    else:
        ratio = (out @ out.mT) / (scale @ scale.mT)
        torch.testing.assert_close(ratio, ratio[..., :1, :1].expand_as(ratio))


def test_entropy_control_inside_projection_with_schedule_and_gradient():
    loc, L, old_loc, old_L = random_problem((3,), 3, seed=7)
    sched = EntropySchedule("linear", target=10.0, initial=0.0, total_steps=10)
    proj = KLProjection(0.05, 0.01, entropy_schedule=sched)
    res0 = proj(loc, L, old_loc, old_L)
    assert "entropy_bound" not in res0.diagnostics  # no step given: no entropy control
    res = proj(loc, L, old_loc, old_L, step=5)
    h = gaussian_entropy(res.scale_tril)
    assert float(res.diagnostics["entropy_bound"]) == 5.0
    assert bool((h >= 5.0 - 1e-10).all())
    base = gaussian_entropy(res0.scale_tril)
    expected = torch.where(base < 5.0, torch.full_like(base, 5.0), base)
    torch.testing.assert_close(h, expected)
    assert float(res.diagnostics["frac_entropy_projected"]) == pytest.approx(float((base < 5.0).double().mean()))

    def fn(L_in):
        return proj(loc, L_in, old_loc, old_L, entropy_bound=5.0).scale_tril

    assert torch.autograd.gradcheck(fn, (L.clone().requires_grad_(True),), eps=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- factory


def test_factory_and_identity():
    assert isinstance(make_projection("kl", eps_mean=0.1, eps_cov=0.1), KLProjection)
    assert isinstance(make_projection("Frobenius", eps_mean=0.1, eps_cov=0.1), FrobeniusProjection)
    w2 = make_projection("w2", eps_mean=0.1, eps_cov=0.1, scale_prec=False)
    assert isinstance(w2, W2Projection) and not w2.scale_prec
    ident = make_projection("none", eps_mean=0.1, eps_cov=0.1)
    assert isinstance(ident, IdentityProjection)
    with pytest.raises(ValueError, match="unknown projection"):
        make_projection("trpo", eps_mean=0.1, eps_cov=0.1)
    loc, L, old_loc, old_L = random_problem((4,), 3, seed=8)
    res = ident(loc, L, old_loc, old_L)
    assert res.loc is loc and torch.equal(res.scale_tril, L)
    expected = kl_divergence(
        MultivariateNormal(loc, scale_tril=L), MultivariateNormal(old_loc, scale_tril=old_L)
    ).mean()
    total = res.diagnostics["kl_mean_before"] + res.diagnostics["kl_cov_before"]
    torch.testing.assert_close(total, expected)


def test_diagnostics_are_detached_scalars():
    loc, L, old_loc, old_L = random_problem((4,), 3, seed=9)
    L = L.requires_grad_(True)
    for name in ("kl", "frobenius", "w2", "none"):
        res = make_projection(name, eps_mean=0.01, eps_cov=0.001)(loc, L, old_loc, old_L, entropy_bound=-1.0)
        expected_keys = {
            "kl_mean_before", "kl_mean_after", "kl_cov_before", "kl_cov_after",
            "frac_mean_projected", "frac_cov_projected", "solver_iterations", "max_violation",
            "entropy_bound", "entropy_after", "frac_entropy_projected",
        }
        assert expected_keys <= set(res.diagnostics)
        for key, value in res.diagnostics.items():
            assert value.ndim == 0 and not value.requires_grad, key
            assert math.isfinite(float(value)), key


@pytest.mark.parametrize("cls", [FrobeniusProjection, W2Projection])
def test_closed_form_diagnostics_values(cls):
    """The own-metric distances, the fractions projected and the KL parts against the old policy,
    before and after, each from an independent computation."""
    loc, L, old_loc, old_L = random_problem((8,), 3, seed=10)
    proj = cls(0.05, 0.01)
    res = proj(loc, L, old_loc, old_L)
    diag = res.diagnostics
    mean_before, cov_before = _reference_distances(proj.name, loc, L, old_loc, old_L)
    mean_after, cov_after = _reference_distances(proj.name, res.loc, res.scale_tril, old_loc, old_L)
    assert 0 < (mean_before > 0.05).mean() < 1 and 0 < (cov_before > 0.01).mean() <= 1
    for key, value in (("mean_dist_before", mean_before), ("mean_dist_after", mean_after),
                       ("cov_dist_before", cov_before), ("cov_dist_after", cov_after),
                       ("frac_mean_projected", mean_before > 0.05), ("frac_cov_projected", cov_before > 0.01)):
        assert float(diag[key]) == pytest.approx(float(np.mean(value)), rel=1e-8), key
    np.testing.assert_allclose(mean_after, np.minimum(mean_before, 0.05), rtol=1e-8)
    np.testing.assert_allclose(cov_after, np.minimum(cov_before, 0.01), rtol=1e-8)
    assert float(diag["max_violation"]) < 1e-8
    # the KL parts sum to the full KL from torch.distributions, before and after
    old = MultivariateNormal(old_loc, scale_tril=old_L)
    for when, (new_loc, new_L) in (("before", (loc, L)), ("after", (res.loc, res.scale_tril))):
        kl = kl_divergence(MultivariateNormal(new_loc, scale_tril=new_L), old).mean()
        torch.testing.assert_close(diag[f"kl_mean_{when}"] + diag[f"kl_cov_{when}"], kl)
        sigma_old = old_L @ old_L.mT
        diff = (new_loc - old_loc).unsqueeze(-1)
        kl_mean = 0.5 * (diff.mT @ torch.linalg.solve(sigma_old, diff)).squeeze((-2, -1)).mean()
        torch.testing.assert_close(diag[f"kl_mean_{when}"], kl_mean)
