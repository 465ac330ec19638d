"""Property tests (hypothesis) over random SPD matrices, including ill-conditioned ones."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from tests.test_projections_helpers import perturb_scale_tril, random_scale_tril
from torchrl_tce.projections import make_projection

F64 = torch.float64


pytestmark = pytest.mark.usefixtures("single_thread")

problems = st.fixed_dictionaries(
    {
        "seed": st.integers(0, 2**31 - 1),
        "n": st.integers(1, 64),
        "batch": st.integers(1, 4),
        "log_cond_old": st.floats(0.0, 6.0),
        "log_cond_new": st.floats(0.0, 6.0),
        # "near": a perturbation of the old policy (the usual case); else an independent SPD.
        "near": st.booleans(),
        "size": st.floats(0.01, 0.5),
        "log_eps_cov": st.floats(-4.0, -1.0),
        "log_eps_mean": st.floats(-3.0, 0.0),
    }
)


def _extreme(n, near, cond=6.0, size=0.5, eps=-3.0):
    return {
        "seed": n, "n": n, "batch": 4, "log_cond_old": cond, "log_cond_new": cond, "near": near,
        "size": size, "log_eps_cov": eps, "log_eps_mean": -2.0,
    }


# Always-run extreme cases: dimension 64, both condition numbers 1e6, near and far apart.
EXTREMES = [_extreme(64, False), _extreme(64, True), _extreme(63, True, size=0.05, eps=-4.0), _extreme(1, False)]


def with_extremes(test):
    for case in EXTREMES:
        test = example(case)(test)
    return test


PROPERTY_SETTINGS = settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def _make(p, dtype):
    gen = torch.Generator().manual_seed(p["seed"])
    n, batch = p["n"], (p["batch"],)
    old_L = random_scale_tril(batch, n, cond=10 ** p["log_cond_old"], generator=gen)
    if p["near"]:
        L = perturb_scale_tril(old_L, p["size"], generator=gen)
    else:
        L = random_scale_tril(batch, n, cond=10 ** p["log_cond_new"], generator=gen)
    old_loc = torch.randn(*batch, n, generator=gen, dtype=F64)
    loc = old_loc + p["size"] * torch.randn(*batch, n, generator=gen, dtype=F64)
    return [x.to(dtype) for x in (loc, L, old_loc, old_L)]


def _check(name, p, dtype, rtol):
    eps_mean, eps_cov = 10 ** p["log_eps_mean"], 10 ** p["log_eps_cov"]
    proj = make_projection(name, eps_mean=eps_mean, eps_cov=eps_cov)
    inputs = [x.clone().requires_grad_(True) for x in _make(p, dtype)]
    res = proj(*inputs)
    assert torch.isfinite(res.loc).all() and torch.isfinite(res.scale_tril).all()
    assert all(math.isfinite(float(v)) for v in res.diagnostics.values())
    weights = [torch.randn(res.loc.shape, dtype=dtype), torch.randn(res.scale_tril.shape, dtype=dtype)]
    loss = (res.loc * weights[0]).sum() + (res.scale_tril * weights[1]).sum()
    loss.backward()
    for x in inputs:
        assert torch.isfinite(x.grad).all()
    # Bounds, measured in float64 on the returned (possibly float32) tensors.
    ref = [x.detach().to(F64) for x in inputs]
    d_mean, d_cov = proj.distance(*ref)
    a_mean, a_cov = proj.distance(res.loc.detach().to(F64), res.scale_tril.detach().to(F64), ref[2], ref[3])
    for before, after, eps in ((d_mean, a_mean, eps_mean), (d_cov, a_cov, eps_cov)):
        active = before > eps
        assert bool((after <= eps * (1 + rtol)).all())
        torch.testing.assert_close(after[active], torch.full_like(after[active], eps), rtol=rtol, atol=0)
    assert float(res.diagnostics["solver_iterations"]) <= 20


@PROPERTY_SETTINGS
@with_extremes
@given(problems)
def test_kl_projection_properties_float64(p):
    _check("kl", p, F64, rtol=1e-6)


@PROPERTY_SETTINGS
@with_extremes
@given(problems)
def test_kl_projection_properties_float32(p):
    _check("kl", p, torch.float32, rtol=2e-3)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problems, st.sampled_from(["frobenius", "w2"]))
def test_closed_form_projection_properties(p, name):
    _check(name, p, F64, rtol=1e-6)
