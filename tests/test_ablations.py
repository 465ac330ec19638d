"""The TCE ablations: PPO-style clipping instead of the projection, a single segment, the
segment-count configs, TCE std learning, and configs stated over a base config."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import MultivariateNormal

from tests.learning import assert_learns
from tests.test_tce_loss import DT, D, T, critic_module, episode_batch
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import TCELoss
from torchrl_tce.objectives.projected import ratio_gain
from torchrl_tce.projections import make_projection
from torchrl_tce.trainers import ConfigError, TCETrainer, load_config, make_tce
from torchrl_tce.transforms import SegmentSampler


def test_clipped_gain_against_brute_force():
    """min(r A, clip(r) A) on a grid, and no gradient through r where the clip is active in
    the direction that would raise the objective."""
    eps = 0.2
    ratio = torch.linspace(0.3, 2.0, 35).repeat(2).requires_grad_(True)
    advantage = torch.cat([torch.full((35,), 1.5), torch.full((35,), -0.7)])
    gain = ratio_gain(ratio, advantage, eps)
    for r, a, g in zip(ratio.tolist(), advantage.tolist(), gain.tolist()):
        assert g == pytest.approx(min(r * a, max(min(r, 1 + eps), 1 - eps) * a), abs=1e-6)
    gain.sum().backward()
    flat = ((advantage > 0) & (ratio > 1 + eps)) | ((advantage < 0) & (ratio < 1 - eps))
    assert bool((ratio.grad[flat] == 0).all())
    torch.testing.assert_close(ratio.grad[~flat], advantage[~flat])
    assert torch.equal(ratio_gain(ratio, advantage, None), ratio * advantage)


def _loss(num_boundaries=9, clip_epsilon=None, projection="none", seed=0):
    torch.manual_seed(seed)
    mp = ProDMP(num_dof=D, num_basis=4, tau=1.0, alpha=10.0, dt=DT, auto_scale_basis=True)
    net = GaussianMPPolicyNet(3, mp.num_params, hidden=[16], init_std=0.5)
    actor, policy = make_mp_actor(net, mp, T)
    kwargs = {} if projection == "none" else {"eps_mean": 0.05, "eps_cov": 0.01}
    loss = TCELoss(actor, critic_module(), mp, make_projection(projection, **kwargs),
                   clip_epsilon=clip_epsilon, segment_reg=0.0)
    td = SegmentSampler(T, num_boundaries=num_boundaries, seed=seed)(episode_batch(policy, seed))
    return mp, net, loss, td


def test_tce_clip_objective_is_the_clipped_segment_surrogate():
    """TCE-clip: loss_objective = -mean over segments of min(r A, clip(r, 0.8, 1.2) A) with the
    unprojected policy's segment ratios; the policy moved far enough for the clip to act."""
    _, net, loss, td = _loss(clip_epsilon=0.2)
    loss.value_estimator(td)
    old = loss.old_segment_log_prob(td)
    with torch.no_grad():
        net.mean_head.bias.add_(0.4)
    out = loss.actor_loss(td)
    with torch.no_grad():
        loc, scale = net(td["observation"])
        ratio = torch.exp(loss.segment_log_prob(td, loc, scale[0]) - old)
    advantage = td["segments", "advantage"]
    assert float(ratio.max()) > 1.2 or float(ratio.min()) < 0.8
    expected = -torch.minimum(ratio * advantage, ratio.clamp(0.8, 1.2) * advantage).mean()
    assert float(out["loss_objective"].detach()) == pytest.approx(float(expected), rel=1e-5)
    loss.clip_epsilon = None
    unclipped = -(ratio * advantage).mean()
    assert float(loss.actor_loss(td)["loss_objective"].detach()) == pytest.approx(float(unclipped), rel=1e-5)
    assert float(unclipped) != pytest.approx(float(expected), rel=1e-3)


def test_single_segment_is_the_joint_density_of_its_two_boundaries():
    """K = 1: one segment per episode, whose likelihood is the Gaussian of the two boundary
    positions, with the affine map w -> positions read off ProDMP.trajectory column by column."""
    mp, net, loss, td = _loss(num_boundaries=2)
    index = td["segments", "index"]
    assert index.shape == (td.shape[0], 1, 2)
    logp = loss.old_segment_log_prob(td)
    assert logp.shape == (td.shape[0], 1)
    mp64 = ProDMP(num_dof=D, num_basis=4, tau=1.0, alpha=10.0, dt=DT, auto_scale_basis=True,
                  dtype=torch.float64)
    loc, scale = td["loc"].double(), td["scale_tril"][0].double()
    for n in range(td.shape[0]):
        times = (index[n, 0] + 1).double() * DT
        boundary = (td["init_time"][n, 0].double(), td["init_pos"][n].double(), td["init_vel"][n].double())

        def positions(w, boundary=boundary, times=times):
            return ProDMP.flatten_dof_major(mp64.trajectory(w, *boundary, times)[0])

        offset = positions(torch.zeros(mp.num_params, dtype=torch.float64))
        H = torch.stack([positions(e) - offset for e in torch.eye(mp.num_params, dtype=torch.float64)], -1)
        x = ProDMP.flatten_dof_major(td["action", "pos"][n, index[n, 0]].double())
        expected = MultivariateNormal(H @ loc[n] + offset, H @ scale @ scale.T @ H.T).log_prob(x)
        assert float(logp[n, 0]) == pytest.approx(float(expected), abs=2e-3, rel=1e-4)


@pytest.mark.parametrize("segments", [1, 5, 10, 25, 50])
def test_segment_count_configs(segments):
    cfg = load_config(f"configs/tce_segments{segments}_box_pushing_random_init_dense.yaml")
    official = load_config("configs/tce_box_pushing_random_init_dense.yaml")
    assert cfg.segments.num_boundaries == segments + 1
    assert cfg.projection == official.projection and cfg.policy == official.policy
    sampler = SegmentSampler(100, cfg.segments.num_boundaries, seed=0)
    index = sampler.segments([4])["index"]
    assert index.shape == (4, segments, 2)
    assert bool((index[..., 1] > index[..., 0]).all()) and int(index.max()) <= 99


def test_ablation_configs_differ_from_the_official_run_only_where_stated():
    official = load_config("configs/tce_box_pushing_random_init_dense.yaml")
    std = load_config("configs/tce_std_box_pushing_random_init_dense.yaml")
    clip = load_config("configs/tce_clip_box_pushing_random_init_dense.yaml")
    assert std.policy.diagonal_cov and not official.policy.diagonal_cov
    assert (clip.projection.name, clip.train.clip_epsilon) == ("none", 0.2)
    assert official.train.clip_epsilon is None
    for cfg in (std, clip):
        assert cfg.train.total_env_steps == official.train.total_env_steps
        assert cfg.mp == official.mp and cfg.critic == official.critic
    bbrl_std = load_config("configs/bbrl_std_box_pushing_random_init_dense.yaml")
    bbrl_cov = load_config("configs/bbrl_cov_box_pushing_random_init_dense.yaml")
    assert (bbrl_std.algorithm, bbrl_std.policy.diagonal_cov, bbrl_cov.policy.diagonal_cov) == ("bbrl", True, False)
    assert (bbrl_cov.policy.epochs, bbrl_cov.critic.epochs, bbrl_cov.projection.trust_region_coef) == (20, 10, 10.0)
    assert bbrl_cov.train.set_variance and bbrl_cov.mp.tau == 1.5


def test_config_base_chain_cycle_and_missing(tmp_path):
    (tmp_path / "a.yaml").write_text("base: b.yaml\nexperiment: a\npolicy:\n  lr: 0.5\n")
    (tmp_path / "b.yaml").write_text("base: ../configs_missing/c.yaml\n")
    with pytest.raises(ConfigError, match="not found.*c.yaml"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text("base: a.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_config(tmp_path / "a.yaml")
    (tmp_path / "b.yaml").write_text(
        "experiment: b\nenv:\n  name: toy/point_mass\npolicy:\n  lr: 0.1\n  epochs: 7\n"
        "train:\n  total_env_steps: 100\n")
    cfg = load_config(tmp_path / "a.yaml", ["policy.epochs=9"])
    assert (cfg.experiment, cfg.policy.lr, cfg.policy.epochs, cfg.env.name) == ("a", 0.5, 9, "toy/point_mass")


def test_tce_std_builds_a_diagonal_projection():
    tce = make_tce(load_config("configs/tce_point_mass.yaml", ["policy.diagonal_cov=true"]))
    assert tce.loss.projection.diagonal and tce.policy_net.diagonal_cov


@pytest.mark.slow
@pytest.mark.parametrize("variant", ["std", "clip"])
def test_tce_ablations_learn_point_mass(tmp_path, variant):
    """TCE std and TCE clip: deterministic return on the same goals before and after 24k steps."""
    extra = {"std": ["policy.diagonal_cov=true"],
             "clip": ["projection.name=none", "train.clip_epsilon=0.2"]}[variant]
    cfg = load_config("configs/tce_point_mass.yaml", [
        f"log.out_dir={tmp_path}", "log.progress_bar=false", "train.total_env_steps=24000",
        "eval.every_iters=0", "seed=3", "eval.final_episodes=0", *extra])
    trainer = TCETrainer(cfg)
    assert_learns(trainer, margin=4.0)
