"""Tests of the TorchRL face: specs, collectors, worker processes, seeding, step-based mode."""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_tce.envs import (
    EpisodicEnv,
    PointMassTask,
    TrajectoryTrackingEnv,
    list_tasks,
    make_env,
    make_task,
)


class RandomRamp(torch.nn.Module):
    """Random straight-line trajectories from the boundary condition (a stand-in policy)."""

    def __init__(self, horizon: int, dt: float, scale: float) -> None:
        super().__init__()
        self.horizon, self.dt, self.scale = horizon, dt, scale

    def forward(self, init_pos: torch.Tensor):
        duration = self.horizon * self.dt
        offset = self.scale * torch.randn_like(init_pos).unsqueeze(-2)
        ramp = torch.arange(1, self.horizon + 1, dtype=init_pos.dtype) / self.horizon
        pos = init_pos.unsqueeze(-2) + ramp.unsqueeze(-1) * offset
        vel = (offset / duration).expand_as(pos)
        return pos, vel


def ramp_policy(horizon: int, dt: float, scale: float) -> TensorDictModule:
    return TensorDictModule(
        RandomRamp(horizon, dt, scale),
        in_keys=["init_pos"],
        out_keys=[("action", "pos"), ("action", "vel")],
    )


def check_episode_batch(data, horizon: int) -> None:
    """Invariants of collected episodic data, whatever the batch shape."""
    data = data.reshape(-1)
    nxt = data["next"]
    step = nxt["step"]
    assert step.batch_size == torch.Size([data.numel(), horizon])
    length = nxt["episode_length"].squeeze(-1)
    valid = step["valid"]
    torch.testing.assert_close(valid, torch.arange(horizon) < length.unsqueeze(-1))
    masked = (step["reward"].squeeze(-1) * valid).sum(-1, keepdim=True)
    torch.testing.assert_close(nxt["reward"], masked, rtol=1e-5, atol=1e-3)
    assert not step["reward"][~valid].any()
    assert nxt["done"].all() and not data["done"].any()
    torch.testing.assert_close(nxt["terminated"] | nxt["truncated"], nxt["done"])
    assert not (nxt["terminated"] & nxt["truncated"]).any()
    # the episode terminated iff a valid step terminated; that step is the last valid one
    step_terminated = step["terminated"].squeeze(-1)
    torch.testing.assert_close(step_terminated.any(-1, keepdim=True), nxt["terminated"])
    last = length - 1
    rows = torch.arange(data.numel())
    assert step["done"].squeeze(-1)[rows, last].all()
    assert (data["init_time"] == 0).all()
    assert torch.isfinite(nxt["step_obs"]).all()


class TestSpecs:
    @pytest.mark.parametrize(
        "name",
        [
            "toy/point_mass",
            "metaworld/reach-v3",
            "box_pushing_dense",
            "box_pushing_random_init_temporal_spatial_sparse",
        ],
    )
    @pytest.mark.parametrize("mode", ["episodic", "step"])
    def test_check_env_specs(self, name, mode):
        env = make_env(name, mode=mode, seed=0)
        check_env_specs(env)
        if mode == "episodic":
            T, D = env.horizon, env.num_dof
            assert env.full_action_spec["action", "pos"].shape == (T, D)
            assert env.observation_spec["step"].shape == (T,)
            assert env.observation_spec["step_obs"].shape[0] == T + 1
        else:
            td = env.rollout(2)
            assert td["next", "is_success"].dtype == torch.bool
        env.close()

    def test_task_names(self):
        names = list_tasks()
        assert len(list_tasks("metaworld/")) == 50
        for reward in ("dense", "temporal_sparse", "temporal_spatial_sparse"):
            assert f"box_pushing_{reward}" in names
            assert f"box_pushing_random_init_{reward}" in names
        with pytest.raises(ValueError, match="box_pushing_dense"):
            make_env("box_pushing_dens")
        with pytest.raises(ValueError, match="mode"):
            make_env("toy/point_mass", mode="episode")

    def test_an_already_made_task_is_used_as_given(self):
        task = PointMassTask()
        env = make_env("toy/point_mass", task=task, full_context=True, seed=3)
        td = env.reset()
        assert env._tracking.env is task
        reference = make_env("toy/point_mass", full_context=True, seed=3).reset()
        torch.testing.assert_close(td["observation"], reference["observation"])
        with pytest.raises(ValueError, match="task or task_kwargs"):
            make_env("toy/point_mass", task=PointMassTask(), render_mode="rgb_array")

    def test_wrong_action_shape_is_a_clear_error(self):
        env = make_env("toy/point_mass")
        td = env.reset()
        td["action"] = {"pos": torch.zeros(49, 2), "vel": torch.zeros(49, 2)}
        with pytest.raises(ValueError, match=r"\(50, 2\)"):
            env.step(td)


class TestEpisodicData:
    def test_matches_the_gymnasium_layer(self):
        env = make_env("toy/point_mass", seed=3)
        reference = TrajectoryTrackingEnv(PointMassTask())
        td = env.reset()
        context, info = reference.reset(seed=3)
        torch.testing.assert_close(td["observation"], torch.as_tensor(context, dtype=torch.float32))
        torch.testing.assert_close(
            td["init_pos"], torch.as_tensor(info["init_pos"], dtype=torch.float32)
        )
        pos = torch.linspace(0.0, 1.5, 50).unsqueeze(-1).expand(50, 2).contiguous()
        vel = torch.full((50, 2), 1.5)
        td["action"] = {"pos": pos, "vel": vel}
        nxt = env.step(td)["next"]
        _, ret, terminated, truncated, out = reference.step(
            {"pos": pos.numpy(), "vel": vel.numpy()}
        )
        length = out["episode_length"]
        assert terminated and 0 < length < 50  # leaves the box: exercises the mask
        assert nxt["episode_length"].item() == length and nxt["terminated"].item()
        f32 = functools.partial(torch.as_tensor, dtype=torch.float32)
        torch.testing.assert_close(nxt["reward"], f32([ret]))
        torch.testing.assert_close(nxt["step_obs"], f32(out["step_obs"]))
        torch.testing.assert_close(nxt["step", "executed_pos"], f32(out["executed_pos"]))
        torch.testing.assert_close(nxt["step", "valid"], torch.as_tensor(out["step_valid"]))
        torch.testing.assert_close(nxt["init_pos"], f32(out["executed_pos"][length - 1]))
        assert nxt["init_time"].item() == pytest.approx(length * 0.02)

    def test_non_finite_trajectory_through_torchrl(self):
        env = make_env("box_pushing_dense", seed=0)
        td = env.reset()
        td["action"] = {"pos": torch.full((100, 7), float("nan")), "vel": torch.zeros(100, 7)}
        nxt = env.step(td)["next"]
        assert nxt["invalid_action"].item() and nxt["done"].item() and not nxt["success"].item()
        assert nxt["reward"].item() == -50.0 and nxt["episode_length"].item() == 1

    def test_single_process_collector(self):
        env = make_env("toy/point_mass", seed=1)
        collector = Collector(
            env,
            ramp_policy(50, 0.02, 0.8),
            frames_per_batch=8,
            total_frames=16,
            auto_register_policy_transforms=False,
        )
        batches = list(collector)
        collector.shutdown()
        assert len(batches) == 2
        data = torch.cat([b.reshape(-1) for b in batches])
        check_episode_batch(data, 50)
        # the random ramps leave the box in some episodes but not all
        terminated = data["next", "terminated"]
        assert terminated.any() and not terminated.all()

    def test_seeding_is_reproducible(self):
        env = make_env("metaworld/reach-v3")
        env.set_seed(5)
        first = [env.reset()["observation"] for _ in range(2)]
        env.set_seed(5)
        second = [env.reset()["observation"] for _ in range(2)]
        torch.testing.assert_close(first, second)
        assert not torch.equal(first[0], first[1])


@pytest.mark.slow
class TestWorkers:
    def test_parallel_env_two_workers(self):
        env = ParallelEnv(2, functools.partial(make_env, "box_pushing_random_init_dense"))
        try:
            check_env_specs(env)
            env.set_seed(3)
            first = env.reset()["observation"]
            env.set_seed(3)
            second = env.reset()["observation"]
            torch.testing.assert_close(first, second)
            assert not torch.equal(first[0], first[1])  # workers get distinct seeds
            data = env.rollout(2, ramp_policy(100, 0.02, 0.2), break_when_any_done=False)
            assert data.batch_size == torch.Size([2, 2])
            check_episode_batch(data, 100)
        finally:
            env.close()

    def test_multisync_collector_two_workers(self):
        collector = MultiSyncCollector(
            [functools.partial(make_env, "metaworld/reach-v3", seed=0)] * 2,
            ramp_policy(500, 0.0125, 0.05),
            frames_per_batch=4,
            total_frames=4,
            weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)},
        )
        try:
            batches = list(collector)
        finally:
            collector.shutdown()
        data = batches[0].reshape(-1)
        assert data.numel() == 4
        check_episode_batch(data, 500)
        assert data["next", "step_obs"].shape == (4, 501, 39)
        assert data["next", "step", "executed_pos"].shape == (4, 500, 4)


def test_episodic_env_type_check():
    with pytest.raises(TypeError, match="TrajectoryTrackingEnv"):
        EpisodicEnv(PointMassTask())


def test_step_mode_truncates_at_the_horizon():
    env = make_env("toy/point_mass", mode="step", seed=0)
    td = env.rollout(60, lambda td: td.set("action", torch.zeros(2)), break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    assert done[49] and not done[:49].any()  # 50-step episodes
    assert td["next", "truncated"].squeeze(-1)[49]
    np.testing.assert_array_equal(td["observation"][50, :4].numpy(), np.zeros(4))  # reset


@pytest.mark.parametrize("task", ["toy/point_mass", "metaworld/reach-v3"])
def test_step_and_episodic_envs_seeded_alike_see_the_same_contexts(task):
    """set_seed(s) seeds the next reset in both modes: the first episodes after it are the
    task's episodes for seed s (GymWrapper alone would reset at once and skip the first)."""
    reference = make_task(task)
    expected = [reference.reset(seed=777)[0], reference.reset()[0], reference.reset()[0]]
    step, episodic = make_env(task, mode="step"), make_env(task)
    mask = episodic.tracking_env.context_mask
    for _ in range(2):  # seeding again starts the same sequence again
        step.set_seed(777)
        episodic.set_seed(777)
        for k, obs in enumerate(expected):
            np.testing.assert_allclose(step.reset()["observation"].numpy(), obs, rtol=1e-6, atol=1e-6,
                                       err_msg=f"step env, episode {k}")
            np.testing.assert_allclose(episodic.reset()["observation"].numpy(), obs[mask], rtol=1e-6, atol=1e-6,
                                       err_msg=f"episodic env, episode {k}")
    assert not np.allclose(expected[0][mask], expected[1][mask])


@pytest.mark.parametrize("workers", [0, 2])
def test_collected_batches_carry_one_copy_of_the_per_step_data(workers):
    from torchrl_tce.envs import PER_STEP_KEYS, drop_reset_copies

    env_fn = functools.partial(make_env, "toy/point_mass", seed=0)
    kwargs = dict(policy=ramp_policy(50, 0.02, 0.3), frames_per_batch=4, total_frames=4,
                  postproc=drop_reset_copies(), auto_register_policy_transforms=False)
    if workers == 0:
        collector = Collector(env_fn, **kwargs)
    else:
        schemes = {"policy": SharedMemWeightSyncScheme(atomic=True)}
        collector = MultiSyncCollector([env_fn] * workers, weight_sync_schemes=schemes, **kwargs)
    batch = next(iter(collector)).reshape(-1)
    collector.shutdown()
    for key in PER_STEP_KEYS:
        assert key not in batch.keys() and key in batch["next"].keys()
    check_episode_batch(batch, 50)
