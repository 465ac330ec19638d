"""SegmentAdvantage against hand computations (loops over the definitions)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_tce.value import SegmentAdvantage

F64 = torch.float64


class TableCritic(torch.nn.Module):
    """V(s) = first feature of the state: values are set directly by the test."""

    def forward(self, obs):
        return obs[..., :1]


def make_batch(values, rewards, terminate_at=None, index=None):
    N, T = rewards.shape
    done = torch.zeros(N, T, 1, dtype=torch.bool)
    done[:, -1] = True
    terminated = torch.zeros_like(done)
    valid = torch.ones(N, T, dtype=torch.bool)
    for n, t in (terminate_at or {}).items():
        done[n, t:] = True
        terminated[n, t:] = True
        valid[n, t + 1:] = False
    return TensorDict({
        ("next", "step_obs"): values[..., None].to(F64),
        ("next", "step", "reward"): rewards[..., None].to(F64),
        ("next", "step", "done"): done,
        ("next", "step", "terminated"): terminated,
        ("next", "step", "valid"): valid,
        "segment_index": index,
    }, [N])


def estimator(**kwargs):
    critic = TensorDictModule(TableCritic(), in_keys=["step_obs"], out_keys=["state_value"])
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
    """A = sum_{t=a+1}^{b} gamma^(t-a-1) r_t + gamma^(b-a) V_{b+1} - V_{a+1}, zero after the end."""
    N, K, _ = index.shape
    out = torch.zeros(N, K, dtype=F64)
    for n in range(N):
        last = int(valid[n].sum()) - 1  # last valid step; states after it are worth 0

        def v(j, n=n, last=last):
            return float(values[n, j]) if j <= last else 0.0

        for k in range(K):
            a, b = int(index[n, k, 0]), int(index[n, k, 1])
            ret = sum(gamma ** (t - a - 1) * float(rewards[n, t]) for t in range(a + 1, b + 1) if t <= last)
            out[n, k] = ret + gamma ** (b - a) * v(b + 1) - v(a + 1)
    return out


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_value_subtraction_and_targets_match_hand_computation(gamma):
    gen = torch.Generator().manual_seed(0)
    N, T = 3, 12
    values = torch.randn(N, T + 1, generator=gen, dtype=F64)
    rewards = torch.randn(N, T, generator=gen, dtype=F64)
    index = torch.tensor([[0, 3], [3, 6], [6, 11]]).expand(N, 3, 2).clone()
    index[1] = torch.tensor([[1, 2], [2, 8], [8, 10]])
    td = make_batch(values, rewards, terminate_at={2: 7}, index=index)
    est = estimator(gamma=gamma, lmbda=0.8, normalize=False)
    est(td)
    valid = td["next", "step", "valid"]
    expected_adv = hand_gae(values, rewards * valid, valid, gamma, 0.8)
    # torchrl's GAE builds its discount factors in float32
    tol = dict(rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(td["next", "step", "advantage"][..., 0], expected_adv, **tol)
    target = td["next", "step", "value_target"][..., 0]
    torch.testing.assert_close(target[valid], (expected_adv + values[:, :-1])[valid], **tol)
    torch.testing.assert_close(td["segment_advantage"], hand_segments(values, rewards, valid, index, gamma))


def test_gae_sum_mode_and_normalisation():
    gen = torch.Generator().manual_seed(1)
    N, T = 4, 10
    values = torch.randn(N, T + 1, generator=gen, dtype=F64)
    rewards = torch.randn(N, T, generator=gen, dtype=F64)
    index = torch.tensor([[0, 4], [4, 9]]).expand(N, 2, 2)
    td = make_batch(values, rewards, index=index)
    estimator(gamma=1.0, lmbda=0.95, mode="gae_sum", normalize=False)(td)
    adv = td["next", "step", "advantage"][..., 0]
    torch.testing.assert_close(td["segment_advantage"][:, 0], adv[:, 1:5].sum(-1))
    torch.testing.assert_close(td["segment_advantage"][:, 1], adv[:, 5:10].sum(-1))
    td2 = make_batch(values, rewards, index=index)
    estimator(gamma=1.0, lmbda=0.95, mode="gae_sum", normalize=True)(td2)
    seg = td2["segment_advantage"]
    assert abs(float(seg.mean())) < 1e-9 and abs(float(seg.std()) - 1) < 1e-6
    torch.testing.assert_close(seg, (td["segment_advantage"] - td["segment_advantage"].mean())
                               / (td["segment_advantage"].std() + 1e-8))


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
    total = td["segment_advantage"].sum(-1)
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
    with pytest.raises(ValueError, match="segment_index"):
        estimator()(make_batch(values, rewards, index=torch.tensor([[[3, 2]]])))
    with pytest.raises(ValueError, match="segment_index"):
        estimator()(make_batch(values, rewards, index=torch.tensor([[[0, 5]]])))
