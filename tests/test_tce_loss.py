"""TCELoss, the MP policy and the critic's running normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch.distributions import MultivariateNormal
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.normalization import RunningNorm
from torchrl_tce.modules.policy import CholeskyHead, GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import TCELoss
from torchrl_tce.projections import kl_cov, kl_mean, make_projection
from torchrl_tce.transforms import SegmentSampler

T, D, N = 40, 2, 12


def setup(contextual_cov=False, projection="kl", seed=0, **proj_kwargs):
    torch.manual_seed(seed)
    mp = ProDMP(num_dof=D, num_basis=4, tau=1.0, alpha=10.0, dt=0.025, auto_scale_basis=True)
    net = GaussianMPPolicyNet(3, mp.num_params, hidden=[16], contextual_cov=contextual_cov, init_std=0.5)
    actor, policy = make_mp_actor(net, mp, T)
    critic = TensorDictModule(torch.nn.Linear(5, 1), in_keys=["step_obs"], out_keys=["state_value"])
    kwargs = {"eps_mean": 0.05, "eps_cov": 0.01, **proj_kwargs}
    loss = TCELoss(actor.module[0], critic, mp, make_projection(projection, **kwargs), entropy_coef=0.01)
    td = TensorDict({"observation": torch.randn(N, 3), "init_time": torch.zeros(N),
                     "init_pos": torch.randn(N, D), "init_vel": torch.zeros(N, D)}, [N])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        policy(td)
    SegmentSampler(T, 0.025, num_boundaries=9, seed=seed)(td)
    td["segment_advantage"] = torch.randn(N, 8)
    td["next", "step_obs"] = torch.randn(N, T + 1, 5)
    td["next", "step", "value_target"] = torch.randn(N, T, 1)
    td["next", "step", "valid"] = torch.ones(N, T, dtype=torch.bool)
    return mp, net, loss, td


def direct_segment_log_prob(mp, loc, scale_tril, td, reg):
    """log N(x; H mu + c, H S H^T + reg*max(diag) I) with a dense H built per segment."""
    out = torch.zeros(td.shape[0], td["segment_times"].shape[1], dtype=torch.float64)
    for n in range(td.shape[0]):
        L = scale_tril if scale_tril.ndim == 2 else scale_tril[n]
        for k in range(td["segment_times"].shape[1]):
            times = td["segment_times"][n, k].double()
            lmap = mp.double().linear_map(times, td["init_time"][n].double(), td["init_pos"][n].double(),
                                          td["init_vel"][n].double())
            H, c = lmap.dense()
            cov = H @ (L.double() @ L.double().T) @ H.T
            cov = cov + reg * cov.diagonal().max() * torch.eye(cov.shape[0], dtype=torch.float64)
            x = ProDMP.flatten_dof_major(td["segment_pos"][n, k].double())
            out[n, k] = MultivariateNormal(H @ loc[n].double() + c, cov).log_prob(x)
    mp.float()
    return out


@pytest.mark.parametrize("contextual_cov", [False, True])
def test_segment_log_prob_matches_direct_multivariate_normal(contextual_cov):
    mp, net, loss, td = setup(contextual_cov)
    logp = loss.old_segment_log_prob(td)
    scale = td["scale_tril"] if contextual_cov else td["scale_tril"][0]
    expected = direct_segment_log_prob(mp, td["loc"], scale, td, loss.segment_reg)
    torch.testing.assert_close(logp.double(), expected, rtol=1e-4, atol=1e-3)
    assert "old_segment_log_prob" in td.keys()  # cached for the epochs of an iteration


def test_unchanged_policy_has_unit_ratio_and_finite_gradients():
    _, net, loss, td = setup()
    out = loss(td)
    assert abs(float(out["ratio_mean"]) - 1) < 1e-4 and abs(float(out["ratio_max"]) - 1) < 1e-3
    # the objective is then -mean(A)
    torch.testing.assert_close(out["loss_objective"], -td["segment_advantage"].mean(), rtol=1e-4, atol=1e-5)
    total = out["loss_objective"] + out["loss_trust_region"] + out["loss_entropy"] + out["loss_critic"]
    total.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


@pytest.mark.parametrize("contextual_cov", [False, True])
def test_projection_bounds_hold_after_updates(contextual_cov):
    """Many aggressive steps on the objective: the projected policy stays in the trust region."""
    _, net, loss, td = setup(contextual_cov, eps_mean=0.01, eps_cov=0.005)
    opt = torch.optim.Adam(net.parameters(), lr=0.05)
    for _ in range(30):
        out = loss.actor_loss(td)
        opt.zero_grad()
        (out["loss_objective"] + out["loss_trust_region"]).backward()
        opt.step()
    with torch.no_grad():
        loc, scale = net(td["observation"])
    proj = loss.projection(loc, scale, td["loc"], td["scale_tril"])
    assert float(kl_mean(loc, td["loc"], td["scale_tril"]).max()) > 0.01  # the net left the region
    mean_kl = kl_mean(proj.loc, td["loc"], td["scale_tril"])
    cov_kl = kl_cov(proj.scale_tril, td["scale_tril"])
    assert float(mean_kl.max()) <= 0.01 * (1 + 1e-3)
    assert float(cov_kl.max()) <= 0.005 * (1 + 1e-3)
    assert float(out["ratio_max"]) < 10  # bounded policy change bounds the ratios


def test_shared_and_materialised_covariance_agree():
    _, net, loss, td = setup()
    out_shared = loss.actor_loss(td)
    td2 = td.clone()
    td2["scale_tril"] = td["scale_tril"].contiguous()  # as stored by a collector
    td2.exclude("old_segment_log_prob", inplace=True)
    net_out = net(td["observation"])
    loc, scale = net_out[0], net_out[1].contiguous()
    logp_full = loss.segment_log_prob(td2, loc, scale)
    logp_shared = loss.segment_log_prob(td2, loc, scale[0])
    torch.testing.assert_close(logp_full, logp_shared, rtol=1e-5, atol=1e-4)
    assert torch.isfinite(out_shared["loss_objective"])


def test_mixed_policy_versions_are_rejected():
    _, _, loss, td = setup()
    td["scale_tril"] = td["scale_tril"].clone()
    td["scale_tril"][0] *= 1.1
    with pytest.raises(ValueError, match="several policy versions"):
        loss.actor_loss(td)


def test_advantage_shape_mismatch_is_rejected():
    _, _, loss, td = setup()
    td["segment_advantage"] = torch.randn(N, 5)
    with pytest.raises(ValueError, match="segment_advantage"):
        loss.actor_loss(td)


def test_critic_loss_is_masked_mse():
    _, _, loss, td = setup()
    td["next", "step", "valid"][:, 30:] = False
    out = loss.critic_loss(td)
    with torch.no_grad():
        values = loss.critic_network.module(td["next", "step_obs"][:, :-1])
    err = (values - td["next", "step", "value_target"]) ** 2
    expected = err[:, :30].mean()
    torch.testing.assert_close(out["loss_critic"], expected)


def test_bad_loss_arguments():
    mp, net, loss, _ = setup()
    with pytest.raises(TypeError, match="projection"):
        TCELoss(loss.actor_network, loss.critic_network, mp, projection="kl")
    with pytest.raises(ValueError, match="entropy_coef"):
        TCELoss(loss.actor_network, loss.critic_network, mp, loss.projection, entropy_coef=-1.0)


# ------------------------------------------------------------------ policy


def test_cholesky_head_initial_std_and_lower_bound():
    head = CholeskyHead(5, min_std=0.1, init_std=0.8)
    L = head(torch.zeros(head.num_raw))
    torch.testing.assert_close(L, 0.8 * torch.eye(5))
    raw = torch.randn(100, head.num_raw) * 10
    L = head(raw)
    assert (L.diagonal(dim1=-2, dim2=-1) >= 0.1).all()
    assert torch.equal(L, torch.tril(L))
    with pytest.raises(ValueError, match="init_std"):
        CholeskyHead(3, min_std=0.5, init_std=0.5)


def test_policy_samples_log_prob_and_deterministic_mode():
    mp = ProDMP(num_dof=D, num_basis=4, tau=1.0, dt=0.025)
    net = GaussianMPPolicyNet(3, mp.num_params, hidden=[16])
    _, policy = make_mp_actor(net, mp, T)
    td = TensorDict({"observation": torch.randn(N, 3), "init_time": torch.zeros(N),
                     "init_pos": torch.randn(N, D), "init_vel": torch.zeros(N, D)}, [N])
    with torch.no_grad():
        with set_exploration_type(ExplorationType.RANDOM):
            out = policy(td.clone())
        direct = MultivariateNormal(out["loc"], scale_tril=out["scale_tril"]).log_prob(out["mp_params"])
        torch.testing.assert_close(out["mp_log_prob"], direct)
        assert (out["mp_params"] != out["loc"]).any()
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            det = policy(td.clone())
        torch.testing.assert_close(det["mp_params"], det["loc"])
        pos, _ = mp.trajectory(det["loc"], td["init_time"], td["init_pos"], td["init_vel"],
                               mp.control_times(td["init_time"], T))
        torch.testing.assert_close(det["action", "pos"], pos)
    with pytest.raises(ValueError, match="parameters"):
        make_mp_actor(GaussianMPPolicyNet(3, 7), mp, T)


def test_running_norm_matches_numpy():
    gen = np.random.default_rng(0)
    norm = RunningNorm(4)
    chunks = [gen.normal(3, 2, size=(n, 4)) for n in (10, 250, 3, 77)]
    for chunk in chunks:
        norm.update(torch.as_tensor(chunk))
    data = np.concatenate(chunks)
    np.testing.assert_allclose(norm.mean.numpy(), data.mean(0), rtol=1e-10)
    np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10)
    masked = RunningNorm(4)
    x = torch.randn(5, 6, 4)
    mask = torch.rand(5, 6) > 0.5
    masked.update(x, mask)
    torch.testing.assert_close(masked.mean, x[mask].double().mean(0))
    with pytest.raises(ValueError, match="non-finite"):
        norm.update(torch.full((2, 4), float("nan")))
