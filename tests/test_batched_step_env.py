"""BatchedStepEnv: ``n`` copies of a step-based task in one env of batch size ``[n]``, checked
against ``n`` separate step envs driven by the same policy."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl._utils import seed_generator
from torchrl.collectors import Collector
from torchrl.envs import SerialEnv
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

from torchrl_tce.envs import BatchedStepEnv, make_step_env
from torchrl_tce.trainers import OnPolicyStepTrainer, load_config, make_on_policy_step
from torchrl_tce.trainers.base import collection_seed
from torchrl_tce.trainers.interaction import StepInteraction, make_step_training_env

KEYS = ("observation", "is_success", "executed_pos")
NEXT_KEYS = (*KEYS, "reward", "done", "terminated", "truncated")


class TowardsGoal(torch.nn.Module):
    """A deterministic point-mass policy: a force towards the goal, so the mass overshoots
    and leaves the box after a number of steps that depends on the goal (episodes of the copies
    end at different steps)."""

    def forward(self, observation):
        return 2.0 * observation[..., 4:6]


def policy():
    return TensorDictModule(TowardsGoal(), ["observation"], ["action"])


def test_collector_batch_equals_separate_envs_with_partial_resets():
    copies, steps, seed = 3, 40, 10
    env = BatchedStepEnv("toy/point_mass", copies, seed=seed)
    collector = Collector(env, policy(), frames_per_batch=copies * steps, total_frames=copies * steps,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.shape == (copies, steps)
    done = batch["next", "done"].squeeze(-1)
    assert done.sum(-1).min() >= 2  # several episodes per copy ...
    assert len({tuple(row.nonzero().squeeze(-1).tolist()) for row in done}) == copies  # ... ending apart
    copy_seed = seed
    for index in range(copies):
        single = make_step_env("toy/point_mass", seed=copy_seed)
        copy_seed = seed_generator(copy_seed)
        reference = single.rollout(steps, policy(), break_when_any_done=False)
        for key in KEYS:
            assert torch.equal(batch[index][key], reference[key]), (index, key)
        for key in NEXT_KEYS:
            assert torch.equal(batch[index]["next", key], reference["next", key]), (index, key)


def test_partial_reset_leaves_the_other_copies_alone():
    env = BatchedStepEnv("toy/point_mass", 3, seed=0)
    action = torch.full((3, 2), 0.3)
    td = env.reset()
    td["action"] = action
    td = env.step(td)["next"]
    before = td["observation"].clone()
    td["_reset"] = torch.tensor([[True], [False], [True]])
    td = env.reset(td)
    assert torch.equal(td["observation"][1], before[1])
    td["action"] = action
    stepped = env.step(td)["next", "observation"]
    seeds = [0, seed_generator(0), seed_generator(seed_generator(0))]
    # copy 1 goes on with its episode: two steps of a separate env
    single = make_step_env("toy/point_mass", seed=seeds[1])
    ref = single.reset()
    for _ in range(2):
        ref["action"] = action[1]
        ref = single.step(ref)["next"]
    assert torch.equal(stepped[1], ref["observation"])
    for index in (0, 2):
        single = make_step_env("toy/point_mass", seed=seeds[index])
        single.reset()
        # a reset copy starts its seed's second episode: the next context of a fresh env
        second = single.reset()
        assert torch.equal(td["observation"][index], second["observation"])
        assert not torch.equal(td["observation"][index], before[index])


def test_set_seed_seeds_the_copies_as_a_serial_env_and_returns_its_next_seed():
    copies = 3
    env = BatchedStepEnv("metaworld/reach-v3", copies)
    serial = SerialEnv(copies, lambda: make_step_env("metaworld/reach-v3"))
    assert env.set_seed(5) == serial.set_seed(5)
    first = env.reset()["observation"]
    torch.testing.assert_close(first, serial.reset()["observation"], rtol=0, atol=0)
    serial.close()
    assert len({tuple(row.tolist()) for row in first}) == copies
    # runs seeded s and s + 1 share no copy's stream (with s + i seeds they would share all but one)
    env.set_seed(6)
    shifted = env.reset()["observation"]
    assert not any(torch.equal(a, b) for a in first for b in shifted)
    # static: every copy starts from the seed's first episode
    assert env.set_seed(9, static_seed=True) == 9
    same = env.reset()["observation"]
    assert torch.equal(same[0], make_step_env("metaworld/reach-v3", seed=9).reset()["observation"])
    assert torch.equal(same[0], same[1])


def test_specs_are_the_single_envs_expanded():
    env = BatchedStepEnv("metaworld/reach-v3", 4, seed=0)
    single = make_step_env("metaworld/reach-v3")
    for spec, one in ((env.full_observation_spec, single.full_observation_spec),
                      (env.full_action_spec, single.full_action_spec),
                      (env.full_reward_spec, single.full_reward_spec),
                      (env.full_done_spec, single.full_done_spec)):
        assert set(spec.keys(True, True)) == set(one.keys(True, True))
        for key in one.keys(True, True):
            assert spec[key].shape == (4, *one[key].shape) and spec[key].dtype == one[key].dtype, key
    check_env_specs(env)  # TorchRL's own check: a rollout matches these specs


def test_bad_copy_counts_and_task_arguments_fail_clearly():
    with pytest.raises(ValueError, match="num_envs"):
        BatchedStepEnv("toy/point_mass", 0)
    with pytest.raises(ValueError, match="num_envs"):
        make_step_training_env("toy/point_mass", num_envs=2, task=object())


def test_gsde_noise_is_drawn_per_copy_and_per_episode(tmp_path):
    cfg = load_config("configs/gsde_point_mass.yaml", [f"log.out_dir={tmp_path}", "log.logger=none"])
    gsde_dims = StepInteraction(cfg).gsde_dims
    env = make_step_training_env(cfg.env.name, seed=0, gsde_dims=gsde_dims, num_envs=3,
                                 **dict(cfg.env.task_kwargs))
    parts = make_on_policy_step(cfg, env=env)
    torch.manual_seed(0)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = env.rollout(120, parts.policy, break_when_any_done=False)
    assert td.shape == (3, 120)
    eps = td["_eps_gSDE"]
    assert not torch.equal(eps[0, 0], eps[1, 0])  # each copy its own matrix
    for row in range(3):
        starts = td[row]["is_init"].squeeze(-1).nonzero().squeeze(-1).tolist()
        assert starts[0] == 0 and len(starts) >= 2
        bounds = [*starts, 120]
        for a, b in zip(bounds[:-1], bounds[1:]):
            assert torch.equal(eps[row, a:b], eps[row, a].expand_as(eps[row, a:b]))
        assert not torch.equal(eps[row, bounds[0]], eps[row, bounds[1]])


def test_ppo_trainer_batch_keeps_copies_apart(tmp_path):
    """Worker x copy x time batches; GAE on the whole batch equals GAE on each copy alone."""
    cfg = load_config("configs/ppo_point_mass.yaml", [f"log.out_dir={tmp_path}", "log.logger=none",
                                                     "env.num_workers=2", "step.envs_per_worker=5"])
    trainer = OnPolicyStepTrainer(cfg)
    collector = trainer._make_collector()
    try:
        batch = next(iter(collector))
    finally:
        collector.shutdown()
    assert batch.shape == (2, 5, 100)
    starts = batch["observation"][..., 0, 4:].reshape(10, 2)
    assert len({tuple(row.tolist()) for row in starts}) == 10  # ten different first contexts
    batch = trainer.to_learner(batch)
    with torch.no_grad():
        whole = trainer.loss.value_estimator(batch.clone())["advantage"]
        for worker in range(2):
            for copy in range(5):
                alone = trainer.loss.value_estimator(batch[worker, copy].clone())["advantage"]
                torch.testing.assert_close(whole[worker, copy], alone, rtol=1e-5, atol=1e-6)


def test_collection_seeds_of_runs_resumes_and_evaluation_never_coincide():
    seeds = [collection_seed(seed, iteration) for seed in range(3) for iteration in range(2000)]
    assert len(set(seeds)) == len(seeds)
    assert not set(seeds) & {seed + 100_000 for seed in range(3)}  # the evaluation envs' seeds
    assert all(0 <= s < 2**32 for s in seeds)


def test_neighbouring_seeds_collect_from_different_episode_streams(tmp_path):
    """Seeds 0 and 1 of a run with 2 workers x 5 copies: no first context in common."""
    contexts = []
    for seed in (0, 1):
        cfg = load_config("configs/ppo_point_mass.yaml", [f"log.out_dir={tmp_path / str(seed)}", "log.logger=none",
                                                         "env.num_workers=2", "step.envs_per_worker=5",
                                                         f"seed={seed}"])
        collector = OnPolicyStepTrainer(cfg)._make_collector()
        try:
            batch = next(iter(collector))
        finally:
            collector.shutdown()
        starts = batch["observation"][..., 0, 4:].reshape(10, 2)
        contexts.append({tuple(row.tolist()) for row in starts})
    assert len(contexts[0]) == len(contexts[1]) == 10
    assert not contexts[0] & contexts[1]


def test_a_single_process_collector_starts_from_its_seed_like_a_worker(tmp_path):
    """``env.num_workers=0``: each copy plays the seeded stream's episodes, those of the same copy of
    worker 0 of a 2-worker collector under the same seed (before, its first episode was the one
    the env drew when built, a repeat of the second)."""
    def collect(workers, batches):
        cfg = load_config("configs/ppo_point_mass.yaml", [f"log.out_dir={tmp_path / str(workers)}", "log.logger=none",
                                                         f"env.num_workers={workers}", "step.envs_per_worker=5"])
        collector = OnPolicyStepTrainer(cfg)._make_collector()
        try:
            return [batch for batch, _ in zip(collector, range(batches))]
        finally:
            collector.shutdown()

    (single,) = collect(0, 1)  # 5 copies x 200 steps: two episodes per copy
    assert single.shape == (5, 200)
    starts = single["observation"][:, ::100, 4:]  # copy x episode x context
    worker0 = torch.stack([batch["observation"][0, :, 0, 4:] for batch in collect(2, 2)], dim=1)
    torch.testing.assert_close(starts, worker0, rtol=0, atol=0)
    assert len({tuple(row.tolist()) for row in starts.reshape(10, 2)}) == 10
