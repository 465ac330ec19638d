"""SegmentSampler: the reference fixed-interval scheme, random boundaries, and its three uses
(a batch, a replay buffer, an env)."""

from __future__ import annotations

import pytest
import torch
from scipy.stats import chisquare
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_tce.envs import make_env
from torchrl_tce.transforms import SegmentSampler


def episodes(n=6, T=100, D=3, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict({("action", "pos"): torch.randn(n, T, D, generator=gen),
                       "init_time": torch.rand(n, generator=gen)}, [n])


@pytest.mark.parametrize("T, B", [(100, 25), (500, 25), (103, 25), (50, 10)])
def test_fixed_scheme_matches_reference_rule(T, B):
    sampler = SegmentSampler(num_steps=T, num_boundaries=B, seed=1)
    stride, spare = T // B, T % B
    offsets = []
    for _ in range(400):
        bounds = sampler.sample_boundaries()
        assert bounds.shape == (B,)
        offsets.append(int(bounds[0]))
        torch.testing.assert_close(torch.diff(bounds), torch.full((B - 1,), stride))
        assert 0 <= int(bounds[0]) and int(bounds[-1]) <= T - 1
    assert set(offsets) == set(range(stride + spare))  # every allowed offset occurs, nothing else
    # and uniformly: chi-square goodness of fit of the offset counts
    counts = torch.bincount(torch.tensor(offsets), minlength=stride + spare)
    assert chisquare(counts.numpy()).pvalue > 1e-3


def test_segments_container_on_a_batch():
    td = SegmentSampler(num_steps=100, num_boundaries=25, seed=0)(episodes())
    assert td["segments"].batch_size == (6, 24)
    index = td["segments", "index"]
    assert index.shape == (6, 24, 2) and index.dtype == torch.int64
    # consecutive segments share their boundary; one draw for the whole batch
    torch.testing.assert_close(index[:, 1:, 0], index[:, :-1, 1])
    assert (index == index[:1]).all()


def test_a_new_draw_replaces_what_was_derived_from_the_old_segments():
    sampler = SegmentSampler(num_steps=100, seed=0)
    td = sampler(episodes())
    td["segments", "advantage"] = torch.ones(6, 24)
    td["segments", "old_log_prob"] = torch.ones(6, 24)
    sampler(td)
    assert set(td["segments"].keys()) == {"index"}


def test_random_mode_per_episode():
    sampler = SegmentSampler(num_steps=40, num_boundaries=6, mode="random", shared=False, seed=3)
    index = sampler(episodes(n=50, T=40))["segments", "index"]
    bounds = torch.cat([index[..., 0], index[..., -1:, 1]], -1)
    assert (torch.diff(bounds, dim=-1) > 0).all()
    assert bounds.min() >= 0 and bounds.max() <= 39
    assert len({tuple(b.tolist()) for b in bounds}) > 40  # episodes draw their own boundaries
    # uniform coverage: every index is a boundary somewhere
    assert set(bounds.flatten().tolist()) == set(range(40))


def test_seeded_sampler_is_reproducible_and_unseeded_follows_torch():
    a = SegmentSampler(100, seed=7)(episodes())["segments", "index"]
    b = SegmentSampler(100, seed=7)(episodes())["segments", "index"]
    torch.testing.assert_close(a, b)
    draws = []
    for _ in range(2):
        torch.manual_seed(11)
        draws.append(SegmentSampler(100, mode="random")(episodes())["segments", "index"])
    torch.testing.assert_close(draws[0], draws[1])


def test_on_a_replay_buffer_segments_are_redrawn_per_sample():
    rb = ReplayBuffer(storage=LazyTensorStorage(16), batch_size=16,
                      transform=SegmentSampler(num_steps=100, mode="random", seed=0))
    data = episodes(n=16)
    data["segments"] = TensorDict(index=torch.zeros(16, 24, 2, dtype=torch.int64),
                                  advantage=torch.ones(16, 24), batch_size=[16, 24])
    rb.extend(data)
    first, second = rb.sample(), rb.sample()
    assert first["segments"].batch_size == (16, 24)
    assert "advantage" not in first["segments"].keys()  # stale advantages never leave the buffer
    assert not torch.equal(first["segments", "index"], second["segments", "index"])


def test_as_an_env_transform():
    env = TransformedEnv(make_env("toy/point_mass", seed=0), SegmentSampler(50, 10, seed=0))
    check_env_specs(env)
    assert env.observation_spec["segments", "index"].shape == (9, 2)
    reset = env.reset()
    assert reset["segments", "index"].shape == (9, 2)
    rollout = env.rollout(1)
    # the episode's own segments at the root (where the loss reads them), copied into "next"
    torch.testing.assert_close(rollout["segments", "index"], rollout["next", "segments", "index"])
    collector = Collector(env, None, frames_per_batch=8, total_frames=8)
    batch = next(iter(collector))
    collector.shutdown()
    index = batch["segments", "index"]
    assert index.shape == (8, 9, 2)
    assert len({int(i) for i in index[:, 0, 0]}) > 1  # each reset draws its episode's own
    assert (index[:, :, 1] - index[:, :, 0] == 5).all()


def test_on_a_batched_env_shared_draws_once_per_reset():
    env = TransformedEnv(SerialEnv(3, lambda: make_env("toy/point_mass", seed=0)),
                         SegmentSampler(50, 10, seed=0))
    index = env.reset()["segments", "index"]
    assert index.shape == (3, 9, 2) and (index == index[:1]).all()
    env.close()


@pytest.mark.parametrize("kwargs, match", [
    ({"num_steps": 1}, "num_steps"),
    ({"num_boundaries": 1}, "num_boundaries"),
    ({"num_boundaries": 200}, "num_boundaries"),
    ({"mode": "uniform"}, "mode"),
])
def test_bad_arguments(kwargs, match):
    args = {"num_steps": 100, **kwargs}
    with pytest.raises(ValueError, match=match):
        SegmentSampler(**args)


def test_wrong_trajectory_length_is_rejected():
    with pytest.raises(ValueError, match="num_steps=50"):
        SegmentSampler(num_steps=50, num_boundaries=5)(episodes(T=100))
