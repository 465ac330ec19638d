"""Tests of the Meta-World v3 adapter (step-based and MP tasks)."""

from __future__ import annotations

import types

import mujoco
import numpy as np
import pytest

from torchrl_tce.envs import (
    METAWORLD_TASK_NAMES,
    MetaWorldTask,
    TrajectoryTrackingEnv,
    list_tasks,
    make_task,
)


@pytest.fixture(scope="module")
def push():
    return MetaWorldTask("push-v3")


def test_all_fifty_tasks_are_named():
    assert len(METAWORLD_TASK_NAMES) == len(set(METAWORLD_TASK_NAMES)) == 50
    assert all(name.endswith("-v3") for name in METAWORLD_TASK_NAMES)
    assert list_tasks("metaworld/") == sorted(f"metaworld/{n}" for n in METAWORLD_TASK_NAMES)


def test_unknown_name_lists_close_matches():
    with pytest.raises(ValueError, match="reach-v3"):
        MetaWorldTask("reach-v2")
    with pytest.raises(ValueError, match="metaworld/reach-v3"):
        make_task("metaworld/reach_v3")


def test_protocol_attributes(push):
    obs, info = push.reset(seed=0)
    assert (push.dt, push.max_episode_steps, push.num_dof) == (0.0125, 500, 4)
    assert obs.shape == (39,) and push.context_mask.all()
    assert info == {"is_success": False, "unstable": False, "invalid_action": False}
    data = push.unwrapped.data
    np.testing.assert_array_equal(push.current_pos[:3], data.mocap_pos[0])
    assert abs(push.current_pos[3]) < 1e-3  # finger joint of the open gripper
    np.testing.assert_array_equal(push.current_vel, np.zeros(4))
    # the goal is observable (last three entries) and within the task's goal space
    goal_space = push.unwrapped.goal_space
    assert np.all(obs[-3:] >= goal_space.low - 1e-9) and np.all(obs[-3:] <= goal_space.high + 1e-9)


def test_tracking_action_is_the_position_delta_law(push):
    push.reset(seed=1)
    mocap = push.unwrapped.data.mocap_pos[0].copy()
    des = np.array([*(mocap + [0.004, -0.003, 0.02]), 0.5])
    action = push.tracking_action(des, np.zeros(4))
    np.testing.assert_allclose(action, [0.4, -0.3, 1.0, 0.5])  # z clipped to the box
    push.step(action)
    np.testing.assert_allclose(push.unwrapped.data.mocap_pos[0], mocap + [0.004, -0.003, 0.01])
    assert push.unwrapped.data.ctrl[0] == 0.5


def test_gripper_dof_is_the_finger_joint_position(push):
    push.reset(seed=2)
    for _ in range(30):
        push.step(np.array([0.0, 0.0, 0.0, 1.0]))  # close
    closed = push.current_pos[3]
    model, data = push.unwrapped.model, push.unwrapped.data
    finger = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "r_close")
    assert closed == data.qpos[model.jnt_qposadr[finger]]
    assert 0.03 < closed <= model.jnt_range[finger][1] + 1e-3
    for _ in range(30):
        push.step(np.array([0.0, 0.0, 0.0, -1.0]))  # open again
    assert abs(push.current_pos[3]) < 1e-3


def test_seeded_resets_are_reproducible():
    a, b = MetaWorldTask("pick-place-v3"), MetaWorldTask("pick-place-v3")
    first = [a.reset(seed=7)[0], a.reset()[0], a.reset()[0]]
    second = [b.reset(seed=7)[0], b.reset()[0], b.reset()[0]]
    for x, y in zip(first, second):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(first[0][-3:], first[1][-3:])  # a new goal per reset
    assert not np.allclose(a.reset(seed=8)[0], first[0])


def test_bad_actions(push):
    obs0, _ = push.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4,\).*\(3,\)"):
        push.step(np.zeros(3))
    mocap = push.unwrapped.data.mocap_pos[0].copy()
    obs, reward, terminated, truncated, info = push.step(np.array([0.0, np.nan, 0.0, 0.0]))
    assert info["invalid_action"] and terminated and reward == push.failure_penalty
    np.testing.assert_array_equal(obs, obs0)  # the last valid observation, the reset's
    np.testing.assert_array_equal(push.unwrapped.data.mocap_pos[0], mocap)  # not simulated
    with pytest.raises(RuntimeError, match="reset"):
        push.step(np.zeros(4))


def test_instability_is_flagged(push):
    push.reset(seed=0)
    first, *_ = push.step(np.zeros(4))
    push.unwrapped.data.qvel[:] = np.nan
    obs, reward, terminated, truncated, info = push.step(np.zeros(4))
    assert info["unstable"] and terminated and not info["is_success"]
    # the last valid observation, not what MuJoCo left after resetting the broken state
    assert reward == push.failure_penalty
    np.testing.assert_array_equal(obs, first)
    with pytest.raises(RuntimeError, match="reset"):
        push.step(np.zeros(4))


def test_reach_success_is_reported():
    """Moving the hand onto the observed goal succeeds; staying at the start does not."""
    env = TrajectoryTrackingEnv(MetaWorldTask("reach-v3"))
    for move, expected in ((True, True), (False, False)):
        context, info = env.reset(seed=3)
        start = info["init_pos"]
        goal = np.array([*context[-3:], -1.0]) if move else start
        s = np.clip(np.arange(1, 501) / 300, 0, 1)[:, None]
        pos = start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (goal - start)
        _, _, _, _, out = env.step({"pos": pos, "vel": np.zeros((500, 4))})
        assert out["success"] is expected
        hand_to_goal = np.linalg.norm(out["step_obs"][-1, :3] - context[-3:])
        assert bool(hand_to_goal < 0.05) is expected


@pytest.mark.filterwarnings("ignore:Constant")
def test_fast_touching_object_agrees_with_metaworld_during_a_grasp():
    """The adapter's array version of ``touching_object`` against Meta-World's own loop at every
    step of a scripted pick-and-place (which grasps the puck), then one episode of the step
    task compared observation by observation with the unpatched env."""
    from metaworld.policies.sawyer_pick_place_v3_policy import SawyerPickPlaceV3Policy

    task = MetaWorldTask("pick-place-v3")
    raw = task.env.unwrapped
    original = type(raw).touching_object
    assert raw.touching_object.__func__ is not original  # the adapter's version is in place
    policy = SawyerPickPlaceV3Policy()
    obs, _ = task.reset(seed=1)
    touching = []
    for _ in range(200):
        obs, *_ = task.step(np.clip(policy.get_action(obs), -1, 1))
        touching.append(raw.touching_object(raw._get_id_main_object()))
        assert touching[-1] == original(raw, raw._get_id_main_object())
    assert 0 < sum(touching) < len(touching)  # both answers occur
    reference = MetaWorldTask("pick-place-v3")
    unpatched = reference.env.unwrapped
    unpatched.touching_object = types.MethodType(original, unpatched)
    rng = np.random.default_rng(0)
    first, _ = task.reset(seed=2)
    second, _ = reference.reset(seed=2)
    for _ in range(100):
        action = np.clip(policy.get_action(first) + 0.3 * rng.standard_normal(4), -1, 1)
        first, r1, *_, info1 = task.step(action)
        second, r2, *_, info2 = reference.step(action)
        np.testing.assert_array_equal(first, second)
        assert r1 == r2 and info1["grasp_success"] == info2["grasp_success"]


@pytest.mark.slow
@pytest.mark.parametrize("name", METAWORLD_TASK_NAMES)
def test_every_task_runs_one_mp_episode(name):
    """Construct, reset and run one full 500-step MP episode holding the start pose, then a few
    step-based steps of the same task."""
    env = TrajectoryTrackingEnv(make_task(f"metaworld/{name}"))
    context, info = env.reset(seed=0)
    assert context.shape == (39,) and np.isfinite(context).all()
    hold = np.broadcast_to(info["init_pos"], (500, 4))
    _, ret, terminated, truncated, out = env.step({"pos": hold, "vel": np.zeros((500, 4))})
    assert (terminated, truncated) == (False, True) and out["episode_length"] == 500
    assert not out["unstable"] and not out["invalid_action"]
    assert isinstance(out["success"], bool)
    assert out["step_obs"].shape == (501, 39) and np.isfinite(out["step_obs"]).all()
    assert ret == pytest.approx(out["step_reward"].sum()) and (out["step_reward"] >= 0).all()
    # holding the commanded pose keeps the hand where it started
    drift = np.linalg.norm(out["step_obs"][1:, :3] - out["step_obs"][0, :3], axis=1)
    assert drift.max() < 0.02
    # the goal part of the observation is the context's goal throughout
    np.testing.assert_allclose(out["step_obs"][:, -3:], np.broadcast_to(context[-3:], (501, 3)))
    # the same task, step-based: a non-finite action is flagged, a regular one is simulated
    task = env.task
    obs, _ = task.reset(seed=1)
    obs, reward, terminated, truncated, step_info = task.step(np.array([1.0, 0.0, 0.0, -1.0]))
    assert np.isfinite(obs).all() and 0.0 <= reward <= 10.0 and not terminated
    assert set(step_info) >= {"is_success", "unstable", "invalid_action", "success"}
