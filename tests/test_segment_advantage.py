"""SegmentAdvantage against hand computations (loops over the definitions)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_tce.value import SegmentAdvantage
from torchrl_tce.value.segment_advantage import masked_normalize, segment_steps

F64 = torch.float64


class TableCritic(torch.nn.Module):
    """V(s) = first feature of the state: values are set directly by the test."""

    def forward(self, obs):
        return obs[..., :1]


def make_batch(values, rewards, terminate_at=None, index=None):
    """Episodes with V(s_j) = values[n, j]; ``terminate_at`` maps an episode to its last step."""
    N, T = rewards.shape
    done = torch.zeros(N, T, 1, dtype=torch.bool)
    done[:, -1] = True
    terminated = torch.zeros_like(done)
    valid = torch.ones(N, T, dtype=torch.bool)
    for n, t in (terminate_at or {}).items():
        done[n, t:] = True
        terminated[n, t:] = True
        valid[n, t + 1:] = False
    td = TensorDict({
        ("next", "step_obs"): values[..., None].to(F64),
        ("next", "step", "reward"): rewards[..., None].to(F64),
        ("next", "step", "done"): done,
        ("next", "step", "terminated"): terminated,
        ("next", "step", "valid"): valid,
    }, [N])
    if index is not None:
        td["segments"] = TensorDict(index=index, batch_size=index.shape[:2])
    return td


def estimator(**kwargs):
    critic = TensorDictModule(TableCritic(), in_keys=[("next", "step_obs")],
                              out_keys=[("next", "step_value")])
    return SegmentAdvantage(value_network=critic, **kwargs)


def hand_gae(values, rewards, valid, gamma, lmbda):
    """Reference GAE with the horizon end (and termination) as terminal."""
    N, T = rewards.shape
    adv = torch.zeros(N, T, dtype=F64)
    for n in range(N):
        running = 0.0
        last = int(valid[n].sum()) - 1
        for t in range(last, -1, -1):
            next_v = 0.0 if t == last else float(values[n, t + 1])
            delta = float(rewards[n, t]) + gamma * next_v - float(values[n, t])
            running = delta + (0.0 if t == last else gamma * lmbda * running)
            adv[n, t] = running
    return adv


def hand_segments(values, rewards, valid, index, gamma):
    """A = sum_{t=a+1}^{b} gamma^(t-a-1) r_t + gamma^(b-a) V_{b+1} - V_{a+1}, zero after the end,
    with the first segment starting at step 0 when the episode ended before it; and the mask of
    the segments that cover a valid step."""
    N, K, _ = index.shape
    out = torch.zeros(N, K, dtype=F64)
    mask = torch.zeros(N, K, dtype=torch.bool)
    for n in range(N):
        last = int(valid[n].sum()) - 1  # last valid step; the states after it are worth 0

        def v(j, n=n, last=last):
            return float(values[n, j]) if j <= last else 0.0

        for k in range(K):
            first, b = int(index[n, k, 0]) + 1, int(index[n, k, 1])
            if k == 0 and first > last:
                first = 0
            if first > last:
                continue
            mask[n, k] = True
            ret = sum(gamma ** (t - first) * float(rewards[n, t]) for t in range(first, b + 1) if t <= last)
            out[n, k] = ret + gamma ** (b - first + 1) * v(b + 1) - v(first)
    return out, mask


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_value_subtraction_and_targets_match_hand_computation(gamma):
    gen = torch.Generator().manual_seed(0)
    N, T = 3, 12
    values = torch.randn(N, T + 1, generator=gen, dtype=F64)
    rewards = torch.randn(N, T, generator=gen, dtype=F64)
    index = torch.tensor([[0, 3], [3, 6], [6, 11]]).expand(N, 3, 2).clone()
    index[1] = torch.tensor([[1, 2], [2, 8], [8, 10]])
    td = make_batch(values, rewards, terminate_at={2: 6}, index=index)
    est = estimator(gamma=gamma, lmbda=0.8, normalize=False)
    est(td)
    valid = td["next", "step", "valid"]
    expected_adv = hand_gae(values, rewards * valid, valid, gamma, 0.8)
    # torchrl's GAE builds its discount factors in float32
    tol = dict(rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(td["next", "step", "advantage"][..., 0], expected_adv, **tol)
    target = td["next", "step", "value_target"][..., 0]
    torch.testing.assert_close(target[valid], (expected_adv + values[:, :-1])[valid], **tol)
    expected, mask = hand_segments(values, rewards, valid, index, gamma)
    torch.testing.assert_close(td["segments", "advantage"], expected)
    torch.testing.assert_close(td["segments", "valid"], mask)
    assert mask.tolist()[2] == [True, True, False]  # episode 2 ended at step 6, before (6, 11)
    torch.testing.assert_close(td["next", "step_value"][..., 0], values)


def test_gae_sum_mode_and_normalisation():
    gen = torch.Generator().manual_seed(1)
    N, T = 4, 10
    values = torch.randn(N, T + 1, generator=gen, dtype=F64)
    rewards = torch.randn(N, T, generator=gen, dtype=F64)
    index = torch.tensor([[0, 4], [4, 9]]).expand(N, 2, 2)
    td = make_batch(values, rewards, index=index)
    estimator(gamma=1.0, lmbda=0.95, mode="gae_sum", normalize=False)(td)
    adv = td["next", "step", "advantage"][..., 0]
    torch.testing.assert_close(td["segments", "advantage"][:, 0], adv[:, 1:5].sum(-1))
    torch.testing.assert_close(td["segments", "advantage"][:, 1], adv[:, 5:10].sum(-1))
    td2 = make_batch(values, rewards, index=index)
    estimator(gamma=1.0, lmbda=0.95, mode="gae_sum", normalize=True)(td2)
    seg = td2["segments", "advantage"]
    assert abs(float(seg.mean())) < 1e-9 and abs(float(seg.std()) - 1) < 1e-6
    torch.testing.assert_close(seg, (td["segments", "advantage"] - td["segments", "advantage"].mean())
                               / (td["segments", "advantage"].std() + 1e-8))


def test_gamma_one_value_subtraction_telescopes_to_return_minus_value():
    """With gamma = 1 and contiguous segments covering steps 1..T-1, the advantages add up to
    sum_{t>=1} r_t - V_1 (the inner values cancel)."""
    gen = torch.Generator().manual_seed(2)
    N, T = 2, 9
    values = torch.randn(N, T + 1, generator=gen, dtype=F64)
    rewards = torch.randn(N, T, generator=gen, dtype=F64)
    bounds = torch.tensor([0, 2, 5, 8])
    index = torch.stack([bounds[:-1], bounds[1:]], -1).expand(N, 3, 2)
    td = make_batch(values, rewards, index=index)
    estimator(gamma=1.0, normalize=False)(td)
    total = td["segments", "advantage"].sum(-1)
    torch.testing.assert_close(total, rewards[:, 1:].sum(-1) - values[:, 1])


def test_bad_arguments_and_indices():
    with pytest.raises(ValueError, match="gamma"):
        estimator(gamma=0.0)
    with pytest.raises(ValueError, match="lmbda"):
        estimator(lmbda=1.5)
    with pytest.raises(ValueError, match="mode"):
        estimator(mode="td")
    values = torch.zeros(1, 6, dtype=F64)
    rewards = torch.zeros(1, 5, dtype=F64)
    with pytest.raises(ValueError, match="segments.*index"):
        estimator()(make_batch(values, rewards, index=torch.tensor([[[3, 2]]])))
    with pytest.raises(ValueError, match="segments.*index"):
        estimator()(make_batch(values, rewards, index=torch.tensor([[[0, 5]]])))
    with pytest.raises(KeyError, match="step_obs"):
        estimator()(make_batch(values, rewards).exclude(("next", "step_obs")))
    with pytest.raises(ValueError, match="prefix"):
        td = make_batch(values, rewards, index=torch.tensor([[[0, 2]]]))
        td["next", "step", "valid"][0, 1] = False
        estimator()(td)


def test_early_termination_masks_later_segments_in_normalisation_and_values():
    """An episode that terminated at step 4 of 20: the segments after it count nowhere, not in
    the normalisation statistics either (they stay exactly 0)."""
    gen = torch.Generator().manual_seed(3)
    N, T = 4, 20
    values = torch.randn(N, T + 1, generator=gen, dtype=F64)
    rewards = torch.randn(N, T, generator=gen, dtype=F64)
    bounds = torch.arange(2, 20, 3)  # 2, 5, ..., 17: 5 segments
    index = torch.stack([bounds[:-1], bounds[1:]], -1).expand(N, -1, -1)
    td = make_batch(values, rewards, terminate_at={1: 4}, index=index)
    estimator(normalize=True)(td)
    raw, mask = hand_segments(values, rewards, td["next", "step", "valid"], index, 1.0)
    assert mask[1].tolist() == [True, False, False, False, False]
    assert mask[[0, 2, 3]].all()
    seg = td["segments", "advantage"]
    assert (seg[~mask] == 0).all()
    kept = raw[mask]
    torch.testing.assert_close(seg[mask], (kept - kept.mean()) / (kept.std() + 1e-8))
    assert abs(float(seg[mask].mean())) < 1e-9


def test_rejected_trajectory_penalty_reaches_the_first_segment():
    """A rejected trajectory is a one-step episode with the penalty at step 0, before any
    segment: its first segment covers step 0, A = penalty - V(s_0); its others do not count."""
    N, T = 3, 12
    values = torch.zeros(N, T + 1, dtype=F64)
    values[:, 0] = torch.tensor([1.0, 2.0, -1.0])
    rewards = torch.zeros(N, T, dtype=F64)
    rewards[0, 0] = -50.0  # rejected trajectory
    rewards[1, :3] = torch.tensor([1.0, 1.0, -10.0])  # failed at step 2, before the first segment
    index = torch.tensor([[3, 6], [6, 9], [9, 11]]).expand(N, 3, 2)
    td = make_batch(values, rewards, terminate_at={0: 0, 1: 2}, index=index)
    estimator(normalize=False)(td)
    seg, mask = td["segments", "advantage"], td["segments", "valid"]
    assert mask.tolist() == [[True, False, False], [True, False, False], [True, True, True]]
    torch.testing.assert_close(seg[0], torch.tensor([-51.0, 0.0, 0.0], dtype=F64))
    torch.testing.assert_close(seg[1], torch.tensor([-8.0 - 2.0, 0.0, 0.0], dtype=F64))
    # an ordinary episode keeps the reference convention: steps 0..3 belong to no segment
    torch.testing.assert_close(seg[2], torch.zeros(3, dtype=F64))
    expected, _ = hand_segments(values, rewards, td["next", "step", "valid"], index, 1.0)
    torch.testing.assert_close(seg, expected)


def test_segment_steps_and_masked_normalize_small_cases():
    index = torch.tensor([[[0, 3], [3, 6]]]).expand(3, 2, 2)
    valid = torch.zeros(3, 8, dtype=torch.bool)
    valid[0, :8], valid[1, :5], valid[2, :1] = True, True, True
    first, last, covered = segment_steps(index, valid)
    assert first.tolist() == [[1, 4], [1, 4], [0, 4]]
    assert covered.tolist() == [[True, True], [True, True], [True, False]]
    with pytest.raises(ValueError, match="at least one valid step"):
        segment_steps(index, torch.zeros(3, 8, dtype=torch.bool))
    values = torch.tensor([[1.0, 5.0], [3.0, 9.0]])
    mask = torch.tensor([[True, False], [True, True]])
    kept = torch.tensor([1.0, 3.0, 9.0])
    expected = torch.tensor([[(1 - kept.mean()) / kept.std(), 0.0],
                             [(3 - kept.mean()) / kept.std(), (9 - kept.mean()) / kept.std()]])
    torch.testing.assert_close(masked_normalize(values, mask, eps=0.0), expected)
    one = masked_normalize(values, torch.tensor([[True, False], [False, False]]))
    assert one.tolist() == [[0.0, 0.0], [0.0, 0.0]]


def test_keys_follow_set_keys_and_tooling_lists_them():
    est = estimator(normalize=False)
    assert ("next", "step_obs") in est.in_keys and ("segments", "index") in est.in_keys
    assert ("segments", "advantage") in est.out_keys and ("next", "step_value") in est.out_keys
    gen = torch.Generator().manual_seed(4)
    values = torch.randn(2, 7, generator=gen, dtype=F64)
    rewards = torch.randn(2, 6, generator=gen, dtype=F64)
    td = make_batch(values, rewards, index=torch.tensor([[0, 2], [2, 5]]).expand(2, 2, 2))
    td.rename_key_(("segments", "index"), ("segs", "idx"))
    est.set_keys(segment_index=("segs", "idx"), segment_advantage="adv", segment_valid="ok")
    est(td)
    expected, mask = hand_segments(values, rewards, torch.ones(2, 6, dtype=torch.bool),
                                   td["segs", "idx"], est.gamma)
    torch.testing.assert_close(td["adv"], expected)
    assert torch.equal(td["ok"], mask) and ("segments", "advantage") not in td.keys(True)
    with pytest.raises(KeyError, match="not found in value network out_keys"):
        est.set_keys(value="state_value")
