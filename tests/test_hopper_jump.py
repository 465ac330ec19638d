"""Hopper jump: the model's facts, replays of the original task (fixture recorded by
scripts/reference/record_hopper_jump.py), the event-reward remap and the env contracts.

Replay bounds are the tightest that hold over the fixture's 48 episodes (both reward variants,
parameter scales 1 and 3; most episodes leave the floor and land again), with the measured worst
case: joints 1e-3 rad (measured 5.7e-4), root x and torso height 3e-4 m (measured 1.7e-4 and
8e-5), per-step rewards 0.01 absolute (measured 3.9e-4; 0.18 % relative), final max height,
goal distance and landing distance 1e-3 m (measured 0, 6.8e-5, 3e-7). The small differences
come from MuJoCo 3 against MuJoCo 2.3.3 in the foot's floor contacts.
"""

from __future__ import annotations

import textwrap
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from tests.rendering import check_offscreen_rendering
from torchrl_tce.envs import make_env
from torchrl_tce.envs.hopper_jump import HOPPER_JUMP_ENV_IDS, HopperJumpEnv

FIXTURE = Path(__file__).parent / "fixtures" / "hopper_jump_original.npz"
# measured on the original's compiled model (MuJoCo 2.3.3)
ORIGINAL_MASSES = [3.665191429188093, 4.057890510886818, 2.7813566959781637, 5.315574769873931]
ORIGINAL_FOOT_SITE = [-0.495315, 0.0, 0.269333]  # at qpos (0.1, 1.3, 0.2, -0.3, -0.2, 0.4)


@pytest.fixture(scope="module")
def original() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


def _cases(original):
    for variant in original["variants"]:
        for std in original["stds"]:
            yield str(variant), f"{variant}/std{std:g}/"


def test_model_matches_the_original_facts() -> None:
    env = HopperJumpEnv()
    m, d = env.model, env.data
    np.testing.assert_allclose(m.body_mass[1:5], ORIGINAL_MASSES, rtol=1e-12)
    assert m.opt.timestep == pytest.approx(0.002) and env.frame_skip == 4
    assert env.dt == pytest.approx(0.008) and env.max_episode_steps == 250
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    np.testing.assert_allclose(m.dof_armature[3:], 1.0)
    np.testing.assert_allclose(m.dof_damping[3:], 1.0)
    np.testing.assert_allclose(m.dof_armature[:3], 0.0)
    np.testing.assert_allclose(m.actuator_gear[:, 0], 200.0)
    np.testing.assert_allclose(m.actuator_ctrlrange, [[-1.0, 1.0]] * 3)
    np.testing.assert_allclose(m.jnt_range[3:], [[-2.61799, 0], [-2.61799, 0], [-0.785398, 0.785398]],
                               atol=2e-7)
    d.qpos[:] = [0.1, 1.3, 0.2, -0.3, -0.2, 0.4]
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(env.foot_pos, ORIGINAL_FOOT_SITE, atol=1e-6)


def test_replays_match_the_original(original) -> None:
    worst = {"joints": 0.0, "root": 0.0, "reward": 0.0, "final": 0.0}
    for variant, prefix in _cases(original):
        env = HopperJumpEnv(sparse=variant == "HopperJumpSparse")
        for i, seed in enumerate(original[prefix + "seed"]):
            env.reset(seed=int(seed))
            np.testing.assert_array_equal(env.data.qpos, original[prefix + "init_qpos"][i])
            qpos, rewards = [], []
            for t in range(250):
                action = env.tracking_action(original[prefix + "des_pos"][i, t],
                                             original[prefix + "des_vel"][i, t])
                obs, reward, terminated, truncated, info = env.step(action)
                assert not terminated and truncated == (t == 249)
                qpos.append(obs[:6])
                rewards.append(reward)
            error = np.abs(np.array(qpos) - original[prefix + "qpos"][i])
            worst["joints"] = max(worst["joints"], error[:, 3:].max())
            worst["root"] = max(worst["root"], error[:, :2].max())
            worst["reward"] = max(worst["reward"],
                                  np.abs(np.array(rewards) - original[prefix + "step_reward"][i]).max())
            for key in ("max_height", "goal_dist", "contact_dist"):
                worst["final"] = max(worst["final"], abs(info[key] - original[prefix + key][i]))
    assert worst["joints"] < 1e-3, worst
    assert worst["root"] < 3e-4, worst
    assert worst["reward"] < 0.01, worst
    assert worst["final"] < 1e-3, worst


def test_the_fixture_covers_jumps_and_landings(original) -> None:
    """The replays exercise the contact bookkeeping: episodes that land and ones that do not."""
    landed = np.concatenate([original[p + "contact_dist"] for _, p in _cases(original)])
    assert (landed > 0).sum() >= 10 and (landed == 0).sum() >= 3


def test_rewards_follow_the_formulas() -> None:
    """Sparse: only the action cost before the last step, then the jump terms; dense: every
    step the healthy, height and distance terms (recomputed here from the env's state)."""
    rng = np.random.default_rng(0)
    for sparse in (True, False):
        env = HopperJumpEnv(sparse=sparse)
        env.reset(seed=4)
        max_height = 0.0
        for t in range(250):
            action = rng.uniform(-1, 1, 3)
            _, reward, _, _, info = env.step(action)
            # heights and the foot site come from the last substep's kinematics (MuJoCo's xpos
            # after mj_step), as in the original
            height = env.data.xpos[env.model.body("torso").id, 2]
            max_height = max(max_height, height)
            cost = 1e-3 * np.sum(action**2)
            goal_dist = np.linalg.norm(env.foot_pos - env.goal)
            healthy = float(env.data.qpos[1] > 0.5 and np.all(np.abs(
                np.concatenate([env.data.qpos, env.data.qvel])[2:]) < 100))
            if sparse and t < 249:
                expected = -cost
            elif sparse:
                contact = env.contact_dist if env.contact_dist else 5.0
                expected = 2 * healthy + 10 * max_height - 3 * goal_dist - 2 * contact - cost
            else:
                expected = healthy + 3 * height - 3 * goal_dist - cost
            assert reward == pytest.approx(expected, abs=1e-9), (sparse, t)
        assert info["max_height"] == pytest.approx(max_height)


def test_event_rewards_are_collected_on_the_lift_off_step() -> None:
    """The episodic env moves every reward from the first lift-off step on onto that step; the
    return and the rewards before it are those of the plain execution."""
    env = make_env("hopper_jump_sparse", seed=3)
    plain = make_env("hopper_jump_sparse", seed=3, collect_event_rewards=False)
    task = HopperJumpEnv(sparse=True)
    td = env.rand_step(env.reset())
    td_plain = plain.reset()
    td_plain["action"] = td["action"].clone()
    td_plain = plain.step(td_plain)
    remapped = td["next", "step", "reward"].squeeze(-1).double()
    rewards = td_plain["next", "step", "reward"].squeeze(-1).double()
    # the lift-off step, from the task run on the same trajectory
    task.reset(seed=3)
    lift_off = None
    for k in range(250):
        task.step(task.tracking_action(td["action", "pos"][k].double().numpy(),
                                       td["action", "vel"][k].double().numpy()))
        if lift_off is None and task.has_left_floor:
            lift_off = k
    assert lift_off is not None and 0 < lift_off < 249
    torch.testing.assert_close(remapped[:lift_off], rewards[:lift_off])
    assert float(remapped[lift_off]) == pytest.approx(float(rewards[lift_off:].sum()), rel=1e-5)
    assert bool((remapped[lift_off + 1:] == 0).all())
    assert float(td["next", "reward"]) == pytest.approx(float(td_plain["next", "reward"]), rel=1e-6)
    with pytest.raises(ValueError, match="episodic"):
        make_env("hopper_jump_sparse", mode="step", collect_event_rewards=False)


def test_envs_expose_the_jump_measures() -> None:
    episodic = make_env("hopper_jump_sparse")
    check_env_specs(episodic)
    episodic.set_seed(1)
    td = episodic.rand_step(episodic.reset())
    task = HopperJumpEnv(sparse=True)
    task.reset(seed=1)
    for k in range(250):
        _, _, _, _, info = task.step(task.tracking_action(td["action", "pos"][k].double().numpy(),
                                                          td["action", "vel"][k].double().numpy()))
    for key in ("max_height", "goal_dist"):
        assert float(td["next", key]) == pytest.approx(info[key], abs=1e-4)
    step = make_env("hopper_jump", mode="step", seed=1)
    check_env_specs(step)
    rollout = step.rollout(60)
    nxt = rollout["next"]
    assert nxt["max_height"].shape == (60,) and not bool(nxt["done"].any())
    # max_height is the running maximum of the torso height after each step (observation[1],
    # the root's z; the reset pose is not counted), goal_dist the norm of foot minus goal (12:15)
    heights = nxt["observation"][:, 1].double()
    torch.testing.assert_close(nxt["max_height"].double(), torch.cummax(heights, 0).values, rtol=0, atol=1e-6)
    assert float(heights[-1]) < float(nxt["max_height"][-1]) - 0.01  # the hopper has come down
    torch.testing.assert_close(nxt["goal_dist"].double(), nxt["observation"][:, 12:15].double().norm(dim=-1),
                               rtol=0, atol=1e-6)


def test_gymnasium_contracts() -> None:
    assert set(HOPPER_JUMP_ENV_IDS) == {"torchrl_tce/HopperJump-v0", "torchrl_tce/HopperJumpSparse-v0"}
    for env_id, sparse in (("torchrl_tce/HopperJump-v0", False), ("torchrl_tce/HopperJumpSparse-v0", True)):
        made = gym.make(env_id)
        assert made.spec.max_episode_steps == 250 and made.unwrapped.sparse == sparse
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # infinite observation bounds are intended
            check_env(made.unwrapped, skip_render_check=True)
        made.close()
    env = HopperJumpEnv()
    obs, _ = env.reset(seed=7)
    mask = np.zeros(16, dtype=bool)
    mask[[3, 4, 5, 15]] = True  # initial joints and goal x: the original's context
    np.testing.assert_array_equal(env.context_mask, mask)
    assert 0.3 <= obs[15] <= 1.35 and obs[1] == 1.5
    assert -0.5 <= obs[3] <= 0 and -0.2 <= obs[4] <= 0 and 0 <= obs[5] <= 0.785
    np.testing.assert_allclose(obs[12:15], env.foot_pos - env.goal)
    _, reward, terminated, _, info = env.step(np.array([np.nan, 0, 0]))
    assert terminated and info["invalid_action"] and reward == -50.0
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(2))
    with pytest.raises(ValueError, match="render_mode"):
        HopperJumpEnv(render_mode="video")


def test_rgb_array_rendering_offscreen() -> None:
    script = textwrap.dedent(
        """
        import numpy as np
        from torchrl_tce.envs.hopper_jump import HopperJumpEnv
        env = HopperJumpEnv(render_mode="rgb_array", width=96, height=64)
        env.reset(seed=0)
        a = env.render()
        for _ in range(60):
            env.step(np.array([1.0, -1.0, 1.0]))
        b = env.render()
        env.close()
        assert a.shape == (64, 96, 3) and a.dtype == np.uint8, (a.shape, a.dtype)
        assert a.std() > 10.0, a.std()
        assert np.abs(a.astype(int) - b.astype(int)).sum() > 1000
        print("RENDER_OK")
        """
    )
    check_offscreen_rendering(script)


def test_training_logs_the_jump_measures(tmp_path) -> None:
    from torchrl_tce.trainers import load_config, make_trainer

    cfg = load_config("configs/tce_hopper_jump_sparse.yaml", [
        "train.episodes_per_iter=4", "train.total_env_steps=2000", "policy.epochs=1", "critic.epochs=1",
        "env.num_workers=0", "eval.every_iters=1", "eval.episodes=2", "eval.final_episodes=2",
        f"log.out_dir={tmp_path}", "log.logger=none", "log.progress_bar=false"])
    trainer = make_trainer(cfg)
    history = trainer.train()
    assert len(history) == 2
    for row in history:
        assert row["train_max_height"] > 1.4 and row["eval_max_height"] > 1.4
        assert 0 < row["train_goal_dist"] < 5 and 0 < row["eval_goal_dist"] < 5
    header = (tmp_path / "history.csv").read_text().splitlines()[0].split(",")
    assert {"train_max_height", "eval_max_height", "train_goal_dist", "eval_goal_dist"} <= set(header)
    import json

    final = json.loads((tmp_path / "final_eval.json").read_text())
    measured = trainer.evaluate_episodes(episodes=2, seed=cfg.eval.final_seed)
    assert final["max_height"] == pytest.approx(measured["max_height"])
    assert final["goal_dist"] == pytest.approx(measured["goal_dist"])


def test_a_failed_episode_reports_no_measure() -> None:
    """A non-finite trajectory is not simulated: its measures are NaN, not the reset's values."""
    env = make_env("hopper_jump_sparse", seed=2)
    td = env.reset()
    td["action", "pos"] = torch.full((250, 3), float("nan"))
    td["action", "vel"] = torch.zeros(250, 3)
    out = env.step(td)
    assert bool(out["next", "invalid_action"]) and float(out["next", "reward"]) == -50.0
    assert torch.isnan(out["next", "max_height"]).all() and torch.isnan(out["next", "goal_dist"]).all()
