"""BBRLLoss: parameter-space likelihood, return-minus-context-value advantage, set_variance,
diagonal BBRL std, and BBRL learning the point mass."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.entropy_gradient import assert_entropy_gradient
from tests.learning import assert_learns
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import BBRLLoss
from torchrl_tce.projections import kl_cov, make_projection
from torchrl_tce.trainers import TCETrainer, load_config

N, CTX, D, T = 16, 3, 2, 20
BBRL_POINT_MASS = "configs/bbrl_cov_point_mass.yaml"


def log_density(x, loc, scale_tril):
    """log N(x; loc, L L^T) written out in float64: -1/2 |L^-1 (x - mu)|^2 - sum log L_ii - P/2 log 2 pi."""
    x, loc, scale_tril = x.double(), loc.double(), scale_tril.double()
    z = torch.linalg.solve_triangular(scale_tril.expand(*x.shape[:-1], -1, -1),
                                      (x - loc).unsqueeze(-1), upper=False).squeeze(-1)
    half_logdet = scale_tril.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    return -0.5 * (z**2).sum(-1) - half_logdet - 0.5 * x.shape[-1] * math.log(2 * math.pi)


def make_loss(diagonal=False, projection="none", critic_bias=0.0, trust_region_coef=1.0, **kwargs):
    torch.manual_seed(0)
    mp = ProDMP(num_dof=D, num_basis=3, tau=1.0, dt=0.05)
    net = GaussianMPPolicyNet(CTX, mp.num_params, hidden=[16], init_std=0.5, diagonal_cov=diagonal)
    actor, policy = make_mp_actor(net, mp, T)
    critic_net = torch.nn.Linear(CTX, 1)
    with torch.no_grad():
        critic_net.weight.copy_(torch.tensor([[1.0, -2.0, 0.5]]))
        critic_net.bias.fill_(critic_bias)
    critic = TensorDictModule(critic_net, in_keys=["observation"], out_keys=["state_value"])
    proj_kwargs = ({"eps_mean": 0.05, "eps_cov": 1e-3, "trust_region_coef": trust_region_coef}
                   if projection != "none" else {})
    if diagonal and projection != "none":
        proj_kwargs["diagonal"] = True
    loss = BBRLLoss(actor, critic, make_projection(projection, **proj_kwargs), **kwargs)
    return mp, net, policy, loss


def episodes(policy, terminated=False, seed=1):
    gen = torch.Generator().manual_seed(seed)
    td = TensorDict({"observation": torch.randn(N, CTX, generator=gen), "init_time": torch.zeros(N, 1),
                     "init_pos": torch.zeros(N, D), "init_vel": torch.zeros(N, D),
                     ("next", "observation"): torch.randn(N, CTX, generator=gen),
                     ("next", "reward"): 10 * torch.randn(N, 1, generator=gen),
                     ("next", "done"): torch.ones(N, 1, dtype=torch.bool),
                     ("next", "terminated"): torch.full((N, 1), terminated)}, [N])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        policy(td)
    return td


def perturb(net, scale=0.05, seed=3):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))


@pytest.mark.parametrize("diagonal", [False, True])
def test_likelihood_is_the_parameter_log_density(diagonal):
    """loss_objective = -mean(exp(log N(w; pi) - log N(w; pi_old)) A), the densities written out."""
    _, net, policy, loss = make_loss(diagonal, normalize_advantage=False)
    td = episodes(policy)
    old_loc, old_scale = td["loc"].clone(), td["scale_tril"].clone()
    perturb(net)
    advantage = torch.randn(N, 1, generator=torch.Generator().manual_seed(5))
    td["advantage"] = advantage
    out = loss.actor_loss(td)
    with torch.no_grad():
        loc, scale = net(td["observation"])
    ratio = torch.exp(log_density(td["mp_params"], loc, scale) - log_density(td["mp_params"], old_loc, old_scale))
    expected = -(ratio * advantage.squeeze(-1).double()).mean()
    assert abs(float(out["loss_objective"].detach()) - float(expected)) < 1e-5 * max(1.0, abs(float(expected)))
    assert float(out["ratio_max"]) > 1.001 or float(out["ratio_min"]) < 0.999  # the policy moved


@pytest.mark.parametrize("terminated", [False, True])
def test_advantage_is_return_minus_context_value(terminated):
    """A = R - V(context) with V(c) = [1, -2, 0.5] c + 0.3, whether the task terminated or hit
    its time limit (the next context is never bootstrapped); value targets = returns."""
    _, _, policy, loss = make_loss(critic_bias=0.3, normalize_advantage=False)
    td = episodes(policy, terminated=terminated)
    value = td["observation"] @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
    expected = td["next", "reward"].squeeze(-1) - value
    normalised = (expected - expected.mean()) / expected.std()
    loss.value_estimator(td)
    torch.testing.assert_close(td["advantage"].squeeze(-1), expected, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(td["value_target"], td["next", "reward"])
    loss.normalize_advantage = True
    torch.testing.assert_close(loss.advantage(td).squeeze(-1), normalised, rtol=1e-5, atol=1e-5)


def test_critic_loss_is_mse_against_returns():
    _, _, policy, loss = make_loss(critic_bias=0.3)
    td = episodes(policy)
    value = td["observation"] @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
    expected = ((value - td["next", "reward"].squeeze(-1)) ** 2).mean()
    assert float(loss.critic_loss(td.clone())["loss_critic"].detach()) == pytest.approx(float(expected), rel=1e-5)


def test_set_variance_keeps_only_the_mean_trust_region_term():
    """set_variance: the trust-region loss is the mean part only, and the projected factor it
    hands out for the policy lies inside the covariance bound around the old one."""
    _, net, policy, loss = make_loss(projection="kl", set_variance=True, trust_region_coef=10.0)
    td = episodes(policy)
    old_scale = td["scale_tril"][0].clone()
    with torch.no_grad():
        net.cov_raw.add_(0.5)  # far outside the covariance bound
        net.mean_head.bias.add_(0.3)
    inputs = loss.actor_inputs(td)
    out = loss.actor_loss(inputs)
    assert float(out["kl_cov_before"]) > 10 * loss.projection.eps_cov
    loc, scale = net(td["observation"])
    proj = loss.projection(loc, scale[0], td["loc"], old_scale)
    mean_part = loss.projection.mean_distance(loc, proj.loc, proj.scale_tril).mean()
    assert float(out["loss_trust_region"].detach()) == pytest.approx(10.0 * float(mean_part.detach()), rel=1e-4)
    projected = loss.projected_scale_tril(inputs)
    assert float(kl_cov(projected, old_scale)) <= loss.projection.eps_cov * 1.001
    net.set_shared_scale_tril(projected)
    torch.testing.assert_close(net.shared_scale_tril().detach(), projected, rtol=1e-5, atol=1e-6)


def trainer_for(tmp_path, *overrides, config=BBRL_POINT_MASS):
    return TCETrainer(load_config(config, [f"log.out_dir={tmp_path}", "log.progress_bar=false",
                                           *overrides]))


@pytest.mark.parametrize("config", [BBRL_POINT_MASS, "configs/tce_point_mass.yaml"])
def test_diagonal_variants_stay_diagonal_and_inside_the_bound(tmp_path, config):
    """BBRL std and TCE std: after updates the covariance is exactly diagonal, and each update
    moved it by at most the covariance bound (the diagonal KL projection). BBRL's set_variance
    writes the projected factor; TCE's network factor stays inside through the trust-region loss
    (measured: 0.29-0.45 of the bound per update, seeds 0 and 1)."""
    trainer = trainer_for(tmp_path, "policy.diagonal_cov=true", "train.total_env_steps=4800",
                          "eval.every_iters=0", "eval.final_episodes=0", config=config)
    assert trainer.loss.projection.diagonal and trainer.policy_net.cov_raw.numel() == trainer.prodmp.num_params
    factors = [trainer.policy_net.shared_scale_tril().detach().clone()]
    original_update = trainer.update

    def update_and_record(batch):
        stats = original_update(batch)
        factors.append(trainer.policy_net.shared_scale_tril().detach().clone())
        return stats

    trainer.update = update_and_record
    trainer.train()
    assert len(factors) == trainer.num_iters + 1
    for before, after in zip(factors, factors[1:]):
        assert torch.count_nonzero(after - torch.diag_embed(after.diagonal())) == 0
        assert not torch.equal(before, after)
        moved = float(kl_cov(after.diagonal(), before.diagonal(), diagonal=True))
        assert 0.0 < moved <= trainer.cfg.projection.eps_cov * 1.001


def test_diagonal_projection_rejects_a_full_policy():
    _, net, policy, loss = make_loss(diagonal=True, projection="kl")
    td = episodes(policy)
    td["scale_tril"] = td["scale_tril"] + torch.tril(torch.full((N, net.num_params, net.num_params), 0.01), -1)
    with pytest.raises(ValueError, match="off-diagonal"):
        loss.actor_loss(td)


def test_set_variance_config_needs_bbrl_and_a_shared_covariance(tmp_path):
    from torchrl_tce.trainers import ConfigError

    with pytest.raises(ConfigError, match="train.set_variance"):
        load_config("configs/tce_point_mass.yaml", ["train.set_variance=true"])
    with pytest.raises(ConfigError, match="train.set_variance"):
        load_config(BBRL_POINT_MASS, ["policy.contextual_cov=true"])


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["cov", "std"])
def test_bbrl_learns_point_mass(tmp_path, variant):
    """Deterministic return on the same goals before and after a CI-sized run (32k steps)."""
    extra = ["policy.diagonal_cov=true"] if variant == "std" else []
    trainer = trainer_for(tmp_path, "eval.every_iters=0", "eval.final_episodes=0", "seed=3", *extra)
    assert_learns(trainer, margin=4.0)


def test_forward_works_on_a_clone_and_follows_set_keys():
    """loss(td) leaves the input alone; renaming the data keys gives the same losses."""
    _, net, policy, loss = make_loss(projection="kl", critic_bias=0.3)
    td = episodes(policy)
    perturb(net)
    before = set(td.keys(True, True))
    out = loss(td)
    assert set(td.keys(True, True)) == before  # no advantage / value written into the input
    # loc / scale_tril name both the stored old policy and the actor's outputs: kept
    renamed = TensorDict({"observation": td["observation"], "loc": td["loc"], "scale_tril": td["scale_tril"],
                          "w": td["mp_params"], ("next", "observation"): td["next", "observation"],
                          ("next", "ret"): td["next", "reward"], ("next", "end"): td["next", "done"]},
                         td.batch_size)
    critic = TensorDictModule(loss.critic_network.module, in_keys=["observation"], out_keys=["v"])
    other = BBRLLoss(loss.actor_network, critic, loss.projection)
    other.set_keys(action="w", reward="ret", done="end", terminated="end",
                   advantage="adv", value_target="target")
    assert other.tensor_keys.value == "v"
    out_renamed = other(renamed)
    for key in ("loss_objective", "loss_trust_region", "loss_critic"):
        assert float(out_renamed[key].detach()) == pytest.approx(float(out[key].detach()), rel=1e-6)


def test_missing_inputs_are_named():
    _, _, policy, loss = make_loss()
    td = episodes(policy)
    with pytest.raises(KeyError, match="mp_params"):
        loss.actor_loss(td.exclude("mp_params").set("advantage", torch.zeros(N, 1)))
    with pytest.raises(KeyError, match="scale_tril"):
        loss.actor_loss(td.exclude("scale_tril").set("advantage", torch.zeros(N, 1)))
    bad = td.clone()
    bad["mp_params"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        loss.actor_loss(bad.set("advantage", torch.zeros(N, 1)))


@pytest.mark.parametrize("diagonal", [False, True])
def test_entropy_loss_carries_the_entropy_gradient(diagonal):
    """``loss_entropy = -c_H H(pi~)`` is differentiable (at the old policy the projection is
    the identity)."""
    _, net, policy, loss = make_loss(diagonal=diagonal, projection="kl", entropy_coef=0.3)
    assert_entropy_gradient(loss, net, episodes(policy))
