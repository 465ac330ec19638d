"""TCELoss as a TorchRL drop-in, the MP policy and the critic's running normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch.distributions import MultivariateNormal
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.utils import ValueEstimators
from torchrl.objectives.value import GAE

from tests.entropy_gradient import assert_entropy_gradient
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.normalization import RunningNorm
from torchrl_tce.modules.policy import CholeskyHead, GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import TCELoss
from torchrl_tce.projections import EntropySchedule, kl_cov, kl_mean, make_projection
from torchrl_tce.transforms import SegmentSampler
from torchrl_tce.value import SegmentAdvantage

T, D, N, OBS = 40, 2, 12, 5
DT = 0.025


def critic_module():
    return TensorDictModule(torch.nn.Linear(OBS, 1), in_keys=[("next", "step_obs")],
                            out_keys=[("next", "step_value")])


def episode_batch(policy, seed=0, terminate_at=None):
    """Episodes as the episodic env and the policy leave them (step data made up)."""
    gen = torch.Generator().manual_seed(seed)
    td = TensorDict({"observation": torch.randn(N, 3, generator=gen), "init_time": torch.zeros(N, 1),
                     "init_pos": torch.randn(N, D, generator=gen), "init_vel": torch.zeros(N, D)}, [N])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        policy(td)
    done = torch.zeros(N, T, 1, dtype=torch.bool)
    done[:, -1] = True
    terminated = torch.zeros_like(done)
    valid = torch.ones(N, T, dtype=torch.bool)
    for n, t in (terminate_at or {}).items():
        done[n, t:], terminated[n, t:], valid[n, t + 1:] = True, True, False
    td["next", "step_obs"] = torch.randn(N, T + 1, OBS, generator=gen)
    td["next", "step", "reward"] = torch.randn(N, T, 1, generator=gen) * valid[..., None]
    td["next", "step", "done"], td["next", "step", "terminated"] = done, terminated
    td["next", "step", "valid"] = valid
    return td


def setup(contextual_cov=False, projection="kl", seed=0, terminate_at=None, **proj_kwargs):
    torch.manual_seed(seed)
    mp = ProDMP(num_dof=D, num_basis=4, tau=1.0, alpha=10.0, dt=DT, auto_scale_basis=True)
    net = GaussianMPPolicyNet(3, mp.num_params, hidden=[16], contextual_cov=contextual_cov, init_std=0.5)
    actor, policy = make_mp_actor(net, mp, T)
    kwargs = {"eps_mean": 0.05, "eps_cov": 0.01, **proj_kwargs}
    loss = TCELoss(actor, critic_module(), mp, make_projection(projection, **kwargs), entropy_coef=0.01)
    td = SegmentSampler(T, num_boundaries=9, seed=seed)(episode_batch(policy, seed, terminate_at))
    return mp, net, loss, td


def direct_segment_log_prob(mp, loc, scale_tril, td, reg, scope="each"):
    """log N(x; H mu + c, H S H^T + reg*max(diag) I) with a dense H built per segment, the
    positions read from the trajectory at the boundary indices, times t0 + (index + 1) dt; the
    max over the segment's own diagonal (``scope="each"``) or over every segment of the batch."""
    index = td["segments", "index"]
    out = torch.zeros(index.shape[:2], dtype=torch.float64)
    mp64 = ProDMP(num_dof=D, num_basis=4, tau=1.0, alpha=10.0, dt=DT, auto_scale_basis=True,
                  dtype=torch.float64)
    terms = {}
    for n in range(index.shape[0]):
        L = (scale_tril if scale_tril.ndim == 2 else scale_tril[n]).double()
        for k in range(index.shape[1]):
            times = (index[n, k] + 1).double() * DT + td["init_time"][n].double()
            lmap = mp64.linear_map(times, td["init_time"][n, 0].double(), td["init_pos"][n].double(),
                                   td["init_vel"][n].double())
            H, c = lmap.dense()
            terms[n, k] = H @ loc[n].double() + c, H @ (L @ L.T) @ H.T
    batch_max = max(float(cov.diagonal().max()) for _, cov in terms.values())
    for (n, k), (mean, cov) in terms.items():
        largest = batch_max if scope == "batch" else cov.diagonal().max()
        cov = cov + reg * largest * torch.eye(cov.shape[0], dtype=torch.float64)
        x = ProDMP.flatten_dof_major(td["action", "pos"][n, index[n, k]].double())
        out[n, k] = MultivariateNormal(mean, cov).log_prob(x)
    return out


@pytest.mark.parametrize("contextual_cov", [False, True])
def test_segment_log_prob_matches_direct_multivariate_normal(contextual_cov):
    mp, net, loss, td = setup(contextual_cov)
    logp = loss.old_segment_log_prob(td)
    scale = td["scale_tril"] if contextual_cov else td["scale_tril"][0]
    expected = direct_segment_log_prob(mp, td["loc"], scale, td, loss.segment_reg)
    torch.testing.assert_close(logp.double(), expected, rtol=1e-4, atol=1e-3)
    assert ("segments", "old_log_prob") in td.keys(True)  # cached inside the segment container


@pytest.mark.parametrize("contextual_cov", [False, True])
def test_segment_reg_scope_batch_takes_one_maximum_over_the_batch(contextual_cov):
    """``segment_reg_scope="batch"``: the regulariser is reg times the largest variance of all
    segments of all episodes (the original implementation's choice), not each segment's own."""
    mp, net, loss, td = setup(contextual_cov)
    scale = td["scale_tril"] if contextual_cov else td["scale_tril"][0]
    reg = 1e-2  # large enough for the two scopes to differ far beyond the tolerance
    expected = {scope: direct_segment_log_prob(mp, td["loc"], scale, td, reg, scope) for scope in ("each", "batch")}
    assert (expected["each"] - expected["batch"]).abs().max() > 0.1
    for scope in ("each", "batch"):
        scoped = TCELoss(loss.actor_network, loss.critic_network, mp, loss.projection, segment_reg=reg,
                         segment_reg_scope=scope)
        scoped.make_value_estimator(gamma=1.0, lmbda=0.95)
        logp = scoped.segment_log_prob(td, td["loc"], td["scale_tril"])
        torch.testing.assert_close(logp.double(), expected[scope], rtol=1e-4, atol=1e-3)
    with pytest.raises(ValueError, match="segment_reg_scope"):
        TCELoss(loss.actor_network, loss.critic_network, mp, loss.projection, segment_reg_scope="episode")


def test_forward_is_a_drop_in_that_leaves_the_input_alone():
    """loss(td) on raw collected data (segments only) equals the explicit pipeline, and the
    caller's tensordict gains no key."""
    _, net, loss, td = setup()
    keys_before = set(td.keys(True, True))
    out = loss(td)
    assert set(td.keys(True, True)) == keys_before
    prepared = td.clone()
    loss.value_estimator(prepared)
    explicit = loss.actor_loss(prepared)
    explicit.update(loss.critic_loss(prepared))
    for key in ("loss_objective", "loss_trust_region", "loss_entropy", "loss_critic"):
        torch.testing.assert_close(out[key], explicit[key])
    # unchanged policy: unit ratios, the objective is -mean(A) over the valid segments
    assert abs(float(out["ratio_mean"]) - 1) < 1e-4 and abs(float(out["ratio_max"]) - 1) < 1e-3
    adv = prepared["segments", "advantage"]
    torch.testing.assert_close(out["loss_objective"], -adv.mean(), rtol=1e-4, atol=1e-5)
    total = out["loss_objective"] + out["loss_trust_region"] + out["loss_entropy"] + out["loss_critic"]
    total.backward()
    grads = [p.grad for p in net.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(g.abs().sum() > 0 for g in grads)


def test_resampled_segments_never_reuse_old_log_probs():
    _, net, loss, td = setup()
    sampler = SegmentSampler(T, num_boundaries=9, mode="random", seed=5)
    loss.old_segment_log_prob(td)  # cache for the first segments
    sampler(td)  # same batch, other segments
    out = loss(td)
    assert abs(float(out["ratio_max"]) - 1) < 1e-3 and abs(float(out["ratio_min"]) - 1) < 1e-3


def test_segments_after_termination_leave_the_objective():
    """Episode 0 ends at step 3, before every segment but its first (extended) one; episode 1
    ends mid-way. Huge advantages written on the segments that do not count change nothing."""
    _, net, loss, td = setup(terminate_at={0: 3, 1: 20})
    loss.value_estimator(td)
    valid = td["segments", "valid"]
    index = td["segments", "index"]
    assert valid[0].tolist() == [True] + [False] * 7
    assert valid[1].tolist() == (index[1, :, 0] + 1 <= 20).tolist()
    assert valid[2:].all()
    base = loss.actor_loss(td)["loss_objective"]
    td["segments", "advantage"] = torch.where(valid, td["segments", "advantage"], torch.full_like(valid, 1e6, dtype=torch.float32))
    torch.testing.assert_close(loss.actor_loss(td)["loss_objective"], base)
    # with the unchanged policy the objective is minus the mean over the valid segments only
    torch.testing.assert_close(base, -td["segments", "advantage"][valid].mean(), rtol=1e-4, atol=1e-5)


def test_rejected_trajectory_penalty_reaches_the_policy():
    """A rejected trajectory (one step, penalty at step 0, before every segment): its first
    segment's advantage is penalty - V(s_0), and the policy gradient depends on the penalty."""
    _, net, loss, td = setup(terminate_at={0: 0})
    loss.make_value_estimator(normalize=False)

    def gradient(penalty):
        data = td.clone()
        data["next", "step", "reward"][0, 0] = penalty
        out = loss(data)
        net.zero_grad()
        out["loss_objective"].backward()
        return data, torch.cat([p.grad.flatten() for p in net.parameters()])

    data, with_penalty = gradient(-50.0)
    loss.value_estimator(data)
    value_0 = loss.value_estimator.step_values(data)[0, 0, 0]
    torch.testing.assert_close(data["segments", "advantage"][0, 0], -50.0 - value_0.detach())
    assert data["segments", "valid"][0].tolist() == [True] + [False] * 7
    _, without = gradient(0.0)
    assert (with_penalty - without).abs().max() > 1e-3


def test_entropy_schedule_follows_the_iteration():
    schedule = EntropySchedule("linear", target=-40.0, initial=40.0, total_steps=10)
    _, _, loss, td = setup(entropy_schedule=schedule)
    loss.value_estimator(td)
    out0 = loss(td)
    loss.iteration += 5
    out5 = loss(td)
    assert float(out0["entropy_bound"]) == pytest.approx(40.0)
    assert float(out5["entropy_bound"]) == pytest.approx(0.0)
    assert float(out0["entropy"]) == pytest.approx(40.0, rel=1e-4)  # raised onto the bound
    assert float(out0["frac_entropy_projected"]) == 1.0
    assert float(loss.actor_loss(td, step=10)["entropy_bound"]) == pytest.approx(-40.0)


def test_every_key_follows_set_keys_and_the_actor_in_keys():
    mp, net, loss, td = setup()
    reference = loss(td)
    renames = {"loc": "old_mu", "scale_tril": "old_L", ("action", "pos"): ("traj", "q"),
               "init_time": "t0", "init_pos": "q0", "init_vel": "dq0",
               ("next", "step", "reward"): ("next", "r"), ("next", "step", "done"): ("next", "d"),
               ("next", "step", "terminated"): ("next", "term"), ("next", "step", "valid"): ("next", "ok"),
               ("segments", "index"): ("segs", "idx"), "observation": "context",
               ("next", "step_obs"): ("next", "states")}
    td2 = TensorDict({}, td.batch_size)
    for key in td.keys(True, True):
        td2.set(renames.get(key, key), td.get(key))
    td2 = td2.exclude("segments")
    td2["segs"].batch_size = td["segments"].batch_size
    # the actor reads "context", writes "mu" and "L"; the critic reads ("next", "states")
    actor = TensorDictModule(net, in_keys=["context"], out_keys=["old_mu", "old_L"])
    critic = TensorDictModule(loss.critic_network.module, in_keys=[("next", "states")], out_keys=["v"])
    other = TCELoss(actor, critic, mp, loss.projection, entropy_coef=0.01)
    other.set_keys(loc="old_mu", scale_tril="old_L", action=("traj", "q"), init_time="t0",
                   init_pos="q0", init_vel="dq0", reward=("next", "r"), done=("next", "d"),
                   terminated=("next", "term"), valid=("next", "ok"), segment_index=("segs", "idx"),
                   segment_advantage=("segs", "adv"), segment_valid=("segs", "ok"),
                   old_segment_log_prob=("segs", "old"), value_target=("next", "target"),
                   advantage=("next", "adv"))
    out = other(td2)
    for key in ("loss_objective", "loss_trust_region", "loss_critic"):
        torch.testing.assert_close(out[key], reference[key])
    assert "context" in other.in_keys and ("segs", "idx") in other.in_keys
    assert ("next", "states") in other.in_keys and "observation" not in other.in_keys


def test_missing_keys_are_named():
    _, _, loss, td = setup()
    with pytest.raises(KeyError, match=r"'segments', 'index'.*SegmentSampler"):
        loss(td.exclude("segments"))
    with pytest.raises(KeyError, match="init_pos"):
        loss(td.exclude("init_pos"))
    with pytest.raises(KeyError, match="observation"):
        loss(td.exclude("observation"))
    with pytest.raises(KeyError, match="step_obs"):
        loss(td.exclude(("next", "step_obs")))
    with pytest.raises(KeyError, match=r"'segments', 'advantage'.*value estimator"):
        loss.actor_loss(td)


def test_value_estimator_choices():
    _, _, loss, td = setup()
    assert loss.default_value_estimator == ValueEstimators.GAE
    assert isinstance(loss.value_estimator, SegmentAdvantage)
    assert loss.value_estimator.lmbda == 0.95 and loss.value_estimator.gamma == 1.0
    for value_type, lmbda in ((ValueEstimators.TD0, 0.0), (ValueEstimators.TD1, 1.0),
                              (ValueEstimators.TDLambda, 0.5), ("gae", 0.5)):
        loss.make_value_estimator(value_type, lmbda=lmbda)
        assert loss.value_estimator.lmbda == lmbda
    own = SegmentAdvantage(value_network=loss.critic_network, mode="gae_sum")
    assert loss.make_value_estimator(own).value_estimator is own
    loss.make_value_estimator(SegmentAdvantage, mode="gae_sum", gamma=0.9)
    assert loss.value_estimator.mode == "gae_sum" and loss.value_estimator.gamma == 0.9
    with pytest.raises(ValueError, match="lmbda=0.0"):
        loss.make_value_estimator(ValueEstimators.TD0, lmbda=0.5)
    with pytest.raises(NotImplementedError, match="VTrace"):
        loss.make_value_estimator(ValueEstimators.VTrace)
    with pytest.raises(TypeError, match="SegmentAdvantage"):
        loss.make_value_estimator(GAE(gamma=0.99, lmbda=0.95, value_network=loss.critic_network))
    # keys set on the loss reach the estimator
    loss.set_keys(segment_advantage=("segments", "A"))
    assert loss.value_estimator.tensor_keys.segment_advantage == ("segments", "A")
    assert "loss_objective" in loss.out_keys and "loss_critic" in loss.out_keys


@pytest.mark.parametrize("contextual_cov", [False, True])
def test_projection_bounds_hold_after_updates(contextual_cov):
    """Many aggressive steps on the objective: the projected policy stays in the trust region, and
    the loss's ratios are that projected policy's (a direct computation)."""
    mp, net, loss, td = setup(contextual_cov, eps_mean=0.01, eps_cov=0.005)
    loss.value_estimator(td)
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
    # the loss scores that projected policy: its ratios against the old one, computed directly
    with torch.no_grad():
        out = loss.actor_loss(td)
    old_logp = direct_segment_log_prob(mp, td["loc"], td["scale_tril"], td, loss.segment_reg)
    logp = direct_segment_log_prob(mp, proj.loc, proj.scale_tril, td, loss.segment_reg)
    ratio = torch.exp(logp - old_logp)[td["segments", "valid"]]
    assert float(ratio.max() - ratio.min()) > 0.05
    torch.testing.assert_close(out["ratio_max"].double(), ratio.max(), rtol=2e-3, atol=1e-5)
    torch.testing.assert_close(out["ratio_min"].double(), ratio.min(), rtol=2e-3, atol=1e-5)


def test_shared_and_materialised_covariance_agree():
    _, net, loss, td = setup()
    loc, scale = net(td["observation"])
    logp_full = loss.segment_log_prob(td, loc, scale.contiguous())
    logp_shared = loss.segment_log_prob(td, loc, scale[0])
    torch.testing.assert_close(logp_full, logp_shared, rtol=1e-5, atol=1e-4)


def test_mixed_policy_versions_are_rejected():
    _, _, loss, td = setup()
    td["scale_tril"] = td["scale_tril"].clone()
    td["scale_tril"][0] *= 1.1
    with pytest.raises(ValueError, match="several policy versions"):
        loss(td)


def test_advantage_shape_mismatch_is_rejected():
    _, _, loss, td = setup()
    loss.value_estimator(td)
    loss.set_keys(segment_advantage="advantage")
    td["advantage"] = torch.randn(N, 5)
    with pytest.raises(ValueError, match="advantage"):
        loss.actor_loss(td)


def test_non_finite_trajectory_is_a_clear_error():
    _, _, loss, td = setup()
    td["action", "pos"][3] = float("nan")
    with pytest.raises(ValueError, match="non-finite"):
        loss(td)


def test_critic_loss_is_masked_mse():
    _, _, loss, td = setup()
    td["next", "step", "value_target"] = torch.randn(N, T, 1)
    td["next", "step", "valid"][:, 30:] = False
    out = loss.critic_loss(td)
    with torch.no_grad():
        values = loss.critic_network.module(td["next", "step_obs"][:, :-1])
    err = (values - td["next", "step", "value_target"]) ** 2
    torch.testing.assert_close(out["loss_critic"], err[:, :30].mean())


def test_bad_loss_arguments():
    mp, net, loss, _ = setup()
    with pytest.raises(TypeError, match="projection"):
        TCELoss(loss.actor_network, loss.critic_network, mp, projection="kl")
    with pytest.raises(ValueError, match="entropy_coef"):
        TCELoss(loss.actor_network, loss.critic_network, mp, loss.projection, entropy_coef=-1.0)
    with pytest.raises(TypeError, match="prodmp"):
        TCELoss(loss.actor_network, loss.critic_network, None, loss.projection)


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


def test_policy_samples_and_deterministic_mode():
    mp = ProDMP(num_dof=D, num_basis=4, tau=1.0, dt=DT)
    net = GaussianMPPolicyNet(3, mp.num_params, hidden=[16])
    _, policy = make_mp_actor(net, mp, T)
    td = TensorDict({"observation": torch.randn(N, 3), "init_time": torch.zeros(N),
                     "init_pos": torch.randn(N, D), "init_vel": torch.zeros(N, D)}, [N])
    with torch.no_grad():
        with set_exploration_type(ExplorationType.RANDOM):
            out = policy(td.clone())
        assert "mp_log_prob" not in out.keys()  # the loss scores segments, not the weights
        assert (out["mp_params"] != out["loc"]).any()
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            det = policy(td.clone())
        torch.testing.assert_close(det["mp_params"], det["loc"])
        pos, _ = mp.trajectory(det["loc"], td["init_time"], td["init_pos"], td["init_vel"],
                               mp.control_times(td["init_time"], T))
        torch.testing.assert_close(det["action", "pos"], pos)
        _, logged = make_mp_actor(net, mp, T, log_prob_key="mp_log_prob")
        with set_exploration_type(ExplorationType.RANDOM):
            out = logged(td.clone())
        direct = MultivariateNormal(out["loc"], scale_tril=out["scale_tril"]).log_prob(out["mp_params"])
        torch.testing.assert_close(out["mp_log_prob"], direct)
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


def test_early_terminated_episodes_from_the_env_end_to_end():
    """Real episodes of a point mass whose box is small: many leave it (terminate) early. Their
    segments after the end do not count, those that ended before the first segment count
    through it, and the loss is finite with gradients."""
    from torchrl.collectors import Collector

    from torchrl_tce.envs import drop_reset_copies, make_env

    torch.manual_seed(0)
    env = make_env("toy/point_mass", seed=0, bound=0.03)
    mp = ProDMP(num_dof=2, num_basis=3, tau=1.0, alpha=10.0, dt=env.task.dt, auto_scale_basis=True)
    net = GaussianMPPolicyNet(2, mp.num_params, hidden=[16], init_std=3.0)
    actor, policy = make_mp_actor(net, mp, 50)
    critic = TensorDictModule(torch.nn.Linear(6, 1), in_keys=[("next", "step_obs")],
                              out_keys=[("next", "step_value")])
    loss = TCELoss(actor, critic, mp, make_projection("kl", eps_mean=0.1, eps_cov=0.01))
    collector = Collector(env, policy, frames_per_batch=32, total_frames=32, postproc=drop_reset_copies(),
                          auto_register_policy_transforms=False)
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    SegmentSampler(50, num_boundaries=10, seed=1)(batch)
    loss.value_estimator(batch)
    length = batch["next", "episode_length"].squeeze(-1)
    first_covered = batch["segments", "index"][:, :, 0] + 1
    expected = first_covered < length[:, None]
    expected[:, 0] = True
    assert bool((length < 50).any()) and bool((length <= first_covered[:, 0]).any())
    torch.testing.assert_close(batch["segments", "valid"], expected)
    out = loss(batch)
    total = out["loss_objective"] + out["loss_trust_region"]
    total.backward()
    assert torch.isfinite(total) and all(torch.isfinite(p.grad).all() for p in net.parameters())


@pytest.mark.parametrize("contextual_cov", [False, True])
def test_entropy_loss_carries_the_entropy_gradient(contextual_cov):
    """``loss_entropy`` is ``-c_H H(pi~)`` with its gradient (at the old policy the projection
    is the identity)."""
    _, net, loss, td = setup(contextual_cov=contextual_cov)
    assert_entropy_gradient(loss, net, td)
