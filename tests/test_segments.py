"""SegmentSampler: the reference fixed-interval scheme, random boundaries, gathered positions."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer

from torchrl_tce.transforms import SegmentSampler


def episodes(n=6, T=100, D=3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict({("action", "pos"): torch.randn(n, T, D, generator=gen),
                       "init_time": torch.rand(n, generator=gen)}, [n])


@pytest.mark.parametrize("T, B", [(100, 25), (500, 25), (103, 25), (50, 10)])
def test_fixed_scheme_matches_reference_rule(T, B):
    sampler = SegmentSampler(num_steps=T, dt=0.02, num_boundaries=B, seed=1)
    stride, spare = T // B, T % B
    offsets = set()
    for _ in range(200):
        bounds = sampler.sample_boundaries()
        assert bounds.shape == (B,)
        offsets.add(int(bounds[0]))
        torch.testing.assert_close(torch.diff(bounds), torch.full((B - 1,), stride))
        assert 0 <= int(bounds[0]) and int(bounds[-1]) <= T - 1
    assert offsets == set(range(stride + spare))  # every allowed offset occurs, nothing else


def test_segments_written_with_times_and_positions():
    td = episodes()
    sampler = SegmentSampler(num_steps=100, dt=0.02, num_boundaries=25, seed=0)
    out = sampler(td)
    index, times, pos = out["segment_index"], out["segment_times"], out["segment_pos"]
    assert index.shape == (6, 24, 2) and times.shape == (6, 24, 2) and pos.shape == (6, 24, 2, 3)
    # consecutive segments share their boundary; one draw for the whole batch
    torch.testing.assert_close(index[:, 1:, 0], index[:, :-1, 1])
    assert (index == index[:1]).all()
    for n in range(6):
        for k in range(24):
            for m in range(2):
                i = int(index[n, k, m])
                torch.testing.assert_close(pos[n, k, m], td["action", "pos"][n, i])
                assert abs(float(times[n, k, m]) - (float(td["init_time"][n]) + (i + 1) * 0.02)) < 1e-6


def test_random_mode_per_episode():
    sampler = SegmentSampler(num_steps=40, dt=0.1, num_boundaries=6, mode="random", shared=False, seed=3)
    out = sampler(episodes(n=50, T=40))
    bounds = torch.cat([out["segment_index"][..., 0], out["segment_index"][..., -1:, 1]], -1)
    assert (torch.diff(bounds, dim=-1) > 0).all()
    assert bounds.min() >= 0 and bounds.max() <= 39
    assert len({tuple(b.tolist()) for b in bounds}) > 40  # episodes draw their own boundaries
    # uniform coverage: every index is a boundary somewhere
    assert set(bounds.flatten().tolist()) == set(range(40))


def test_seeded_sampler_is_reproducible():
    a = SegmentSampler(100, 0.02, seed=7)(episodes())["segment_index"]
    b = SegmentSampler(100, 0.02, seed=7)(episodes())["segment_index"]
    torch.testing.assert_close(a, b)


def test_on_a_replay_buffer():
    rb = ReplayBuffer(storage=LazyTensorStorage(16), batch_size=8,
                      transform=SegmentSampler(num_steps=100, dt=0.02, seed=0))
    rb.extend(episodes(n=16))
    sample = rb.sample()
    assert sample["segment_pos"].shape == (8, 24, 2, 3)


@pytest.mark.parametrize("kwargs, match", [
    ({"num_steps": 1}, "num_steps"),
    ({"num_boundaries": 1}, "num_boundaries"),
    ({"num_boundaries": 200}, "num_boundaries"),
    ({"dt": 0.0}, "dt"),
    ({"mode": "uniform"}, "mode"),
])
def test_bad_arguments(kwargs, match):
    args = {"num_steps": 100, "dt": 0.02, **kwargs}
    with pytest.raises(ValueError, match=match):
        SegmentSampler(**args)


def test_wrong_trajectory_length_is_rejected():
    with pytest.raises(ValueError, match="num_steps=50"):
        SegmentSampler(num_steps=50, dt=0.02, num_boundaries=5)(episodes(T=100))
