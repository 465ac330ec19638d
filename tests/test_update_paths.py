"""TCETrainer.update: the default path computes what the reference loop computes, the actor loss
what a direct computation gives, and the update gets every thread back from the collector."""

from __future__ import annotations

import pytest
import torch
from torch.distributions import MultivariateNormal, kl_divergence

from tests.test_tce_loss import direct_segment_log_prob, setup
from torchrl_tce.trainers import TCETrainer, load_config
from torchrl_tce.trainers.tce import torch_threads

POINT_MASS = "configs/tce_point_mass.yaml"
QUIET = ("log.progress_bar=false", "log.logger=none", "eval.every_iters=0", "eval.final_episodes=0")


def config(tmp_path, *overrides):
    return load_config(POINT_MASS, [f"log.out_dir={tmp_path}", *QUIET, *overrides])


def collected(trainer: TCETrainer):
    collector = trainer._make_collector()
    try:
        return next(iter(collector)).reshape(-1)
    finally:
        collector.shutdown()


@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("variant", [
    (),
    ("policy.minibatches=3", "critic.minibatches=2"),
    ("policy.contextual_cov=true", "segments.mode=random"),
])
def test_default_update_equals_the_reference_loop(tmp_path, dtype, variant):
    """Same seed, same collected batch: the same parameters, optimiser states, statistics and
    random numbers drawn after one update (bit for bit on one machine; the tolerances are the
    float ones)."""
    cfg = config(tmp_path, "policy.epochs=4", "critic.epochs=3", f"train.dtype={dtype}", *variant)
    trainers = []
    for reference in (True, False):
        torch.manual_seed(cfg.seed)
        trainers.append(TCETrainer(cfg))
        trainers[-1].reference_update = reference
    raw = collected(trainers[0])
    stats, rng = [], []
    for trainer in trainers:
        torch.manual_seed(7)
        stats.append(trainer.update(trainer.tce.prepare(trainer.tce.to_learner(raw.clone()))))
        rng.append(torch.get_rng_state())
    reference, default = trainers
    tol = {"float32": 1e-4, "float64": 1e-6}[dtype]
    for module in ("policy_net", "critic"):
        expected = getattr(reference, module).state_dict()
        for key, value in getattr(default, module).state_dict().items():
            assert value.dtype == expected[key].dtype
            torch.testing.assert_close(value, expected[key], rtol=tol, atol=tol, msg=key)
    for opt in ("policy_opt", "critic_opt"):
        for p_ref, p_new in zip(getattr(reference, opt).state.values(),
                                getattr(default, opt).state.values()):
            torch.testing.assert_close(p_new["exp_avg_sq"], p_ref["exp_avg_sq"], rtol=tol, atol=tol)
    assert stats[0].keys() == stats[1].keys() and "loss_critic" in stats[0]
    assert stats[1] == pytest.approx(stats[0], rel=tol, abs=tol)
    assert torch.equal(rng[0], rng[1])  # the same minibatches were drawn


def test_actor_loss_matches_a_direct_computation():
    """The objective from dense per-segment Gaussians (float64) of the projected policy and the
    stored old one, and the trust-region term as KL(raw || projected) from torch.distributions;
    the policy has moved out of the trust region, so the projection acts and the raw policy's
    objective is told apart from the projected one's."""
    mp, net, loss, td = setup()
    loss.value_estimator(td)
    old_logp = direct_segment_log_prob(mp, td["loc"], td["scale_tril"][0], td, loss.segment_reg)
    with torch.no_grad():  # a policy that moved away from the old one, beyond the bounds
        for param in net.parameters():
            param.add_(0.2 * torch.randn_like(param))
    out = loss.actor_loss(td)
    assert float(out["frac_mean_projected"]) > 0.5 and float(out["frac_cov_projected"]) == 1.0
    loc, scale = net(td["observation"])
    proj = loss.projection(loc, scale[0], td["loc"], td["scale_tril"][0], step=0)
    valid, advantage = td["segments", "valid"], td["segments", "advantage"].double()

    def objective(new_loc, new_scale):
        logp = direct_segment_log_prob(mp, new_loc.detach(), new_scale.detach(), td, loss.segment_reg)
        return -(torch.exp(logp - old_logp) * advantage)[valid].sum() / valid.sum()

    expected = objective(proj.loc, proj.scale_tril)
    assert abs(float(out["ratio_mean"]) - 1.0) > 1e-3  # the ratios are not trivial
    torch.testing.assert_close(out["loss_objective"].double(), expected, rtol=2e-3, atol=1e-4)
    unprojected = objective(loc, scale[0])
    assert abs(float(unprojected - expected)) > 20 * (2e-3 * abs(float(expected)) + 1e-4)
    raw = MultivariateNormal(loc.detach().double(), scale_tril=scale[0].detach().double())
    projected = MultivariateNormal(proj.loc.double(), scale_tril=proj.scale_tril.double())
    trust_region = loss.projection.trust_region_coef * kl_divergence(raw, projected).mean()
    assert float(trust_region.detach()) > 1e-3
    torch.testing.assert_close(out["loss_trust_region"].double(), trust_region, rtol=1e-4, atol=1e-7)


def test_update_takes_every_thread_back_from_the_collector(tmp_path, monkeypatch):
    """With worker processes the update runs on the threads torch had before the collector
    started, and collection gets the collector's count back."""
    cfg = config(tmp_path, "env.num_workers=2", "train.episodes_per_iter=8",
                 "train.total_env_steps=800", "policy.epochs=1", "critic.epochs=1")
    trainer = TCETrainer(cfg)
    before = torch.get_num_threads()
    seen = {"update": [], "collect": [], "logged": []}
    make_collector, update, log = trainer._make_collector, trainer.update, trainer._log

    def recorded_collector():
        collector = make_collector()
        seen["collect"].append(torch.get_num_threads())
        return collector

    monkeypatch.setattr(trainer, "_make_collector", recorded_collector)
    monkeypatch.setattr(trainer, "update",
                        lambda batch: seen["update"].append(torch.get_num_threads()) or update(batch))
    monkeypatch.setattr(trainer, "_log",
                        lambda row: seen["logged"].append(torch.get_num_threads()) or log(row))
    trainer.train()
    assert seen["update"] == [before, before]
    assert seen["logged"] == seen["collect"] * 2  # back to the collector's count after updates
    assert torch.get_num_threads() == before


def test_torch_threads_restores_the_count_on_errors():
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError), torch_threads(1):
        assert torch.get_num_threads() == 1
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before
