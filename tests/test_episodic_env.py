"""Tests of the trajectory-tracking layer (gymnasium level)."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_tce.envs import (
    DEFAULT_FAILURE_PENALTY,
    MetaWorldTask,
    PointMassTask,
    TrajectoryTrackingEnv,
    check_trackable,
    make_task,
)


def _min_jerk(T: int, dt: float, start: np.ndarray, goal: np.ndarray, duration: float):
    """Min-jerk path from start to goal over ``duration``, then holding; rows at (k+1)*dt."""
    t = np.arange(1, T + 1) * dt
    s = np.clip(t / duration, 0.0, 1.0)
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    dshape = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration * (t < duration)
    return start + shape[:, None] * (goal - start), dshape[:, None] * (goal - start)


def _manual_episode(task, seed, pos, vel):
    """Independent reference: step the task by hand with its own controller."""
    obs, _ = task.reset(seed=seed)
    observations, rewards, executed = [obs], [], []
    for k in range(len(pos)):
        obs, reward, terminated, truncated, _ = task.step(task.tracking_action(pos[k], vel[k]))
        observations.append(obs)
        rewards.append(reward)
        executed.append(task.current_pos)
        if terminated or truncated:
            break
    return np.array(observations), np.array(rewards), np.array(executed), terminated


class TestPointMass:
    def test_episode_equals_manual_stepping(self):
        env = TrajectoryTrackingEnv(PointMassTask())
        context, info = env.reset(seed=4)
        pos, vel = _min_jerk(50, env.dt, np.zeros(2), np.array([0.3, -0.2]), 0.6)
        _, ret, terminated, truncated, out = env.step({"pos": pos, "vel": vel})
        ref_obs, ref_rew, ref_exec, _ = _manual_episode(PointMassTask(), 4, pos, vel)
        np.testing.assert_allclose(out["step_obs"], ref_obs)
        np.testing.assert_allclose(out["step_reward"], ref_rew)
        np.testing.assert_allclose(out["executed_pos"], ref_exec)
        assert ret == pytest.approx(ref_rew.sum())
        assert (terminated, truncated) == (False, True)
        assert out["step_valid"].all() and out["episode_length"] == 50
        assert out["step_truncated"][-1] and not out["step_truncated"][:-1].any()

    def test_reset_exposes_context_and_boundary_condition(self):
        task = PointMassTask(num_dof=3)
        env = TrajectoryTrackingEnv(task)
        context, info = env.reset(seed=1)
        assert info["init_time"] == 0.0
        np.testing.assert_array_equal(info["init_pos"], np.zeros(3))
        np.testing.assert_array_equal(info["init_vel"], np.zeros(3))
        np.testing.assert_array_equal(context, info["observation"][6:])  # the goal
        assert env.observation_space.shape == (3,)
        assert env.action_space["pos"].shape == (50, 3)

    def test_pd_tracking_error_bound(self):
        """Stated bound: a 0.2 m min-jerk move in 0.8 s is followed within 1 cm, settling
        below 1 mm at the end of the episode."""
        env = TrajectoryTrackingEnv(PointMassTask())
        env.reset(seed=0)
        pos, vel = _min_jerk(50, env.dt, np.zeros(2), np.array([0.2, 0.0]), 0.8)
        _, _, _, _, out = env.step((pos, vel))
        assert np.abs(out["executed_pos"] - pos).max() < 1e-2
        assert np.abs(out["executed_pos"][-1] - pos[-1]).max() < 1e-3
        # and is not trivially exact: tracking a path needs feedback
        assert np.abs(out["executed_pos"] - pos).max() > 1e-5

    def test_masking_after_termination(self):
        """Drive the mass out of the box: the steps after the terminating one are invalid."""
        env = TrajectoryTrackingEnv(PointMassTask())
        env.reset(seed=2)
        pos, vel = _min_jerk(50, env.dt, np.zeros(2), np.array([2.0, 0.0]), 0.8)
        _, ret, terminated, truncated, out = env.step({"pos": pos, "vel": vel})
        ref_obs, ref_rew, _, ref_terminated = _manual_episode(PointMassTask(), 2, pos, vel)
        length = len(ref_rew)
        assert ref_terminated and 1 < length < 50
        assert out["episode_length"] == length
        assert (terminated, truncated) == (True, False)
        np.testing.assert_array_equal(out["step_valid"], np.arange(50) < length)
        np.testing.assert_array_equal(out["step_terminated"], np.arange(50) == length - 1)
        np.testing.assert_allclose(out["step_reward"][:length], ref_rew)
        assert not out["step_reward"][length:].any()
        assert ret == pytest.approx(ref_rew.sum())
        np.testing.assert_allclose(out["step_obs"][: length + 1], ref_obs)
        # invalid tail repeats the last valid state (finite for a critic)
        np.testing.assert_array_equal(
            out["step_obs"][length + 1 :], np.broadcast_to(ref_obs[-1], (50 - length, 6))
        )
        assert np.abs(out["step_obs"][length, :2]).max() > 1.0

    def test_wrong_shape_and_type_raise(self):
        env = TrajectoryTrackingEnv(PointMassTask())
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"'pos'.*\(50, 2\).*\(49, 2\)"):
            env.step({"pos": np.zeros((49, 2)), "vel": np.zeros((50, 2))})
        with pytest.raises(ValueError, match="'vel'"):
            env.step({"pos": np.zeros((50, 2)), "vel": np.zeros((50, 3))})
        with pytest.raises(ValueError, match="lacks key"):
            env.step({"pos": np.zeros((50, 2))})
        with pytest.raises(TypeError, match="mapping"):
            env.step(np.zeros((50, 2)))

    def test_step_needs_reset(self):
        env = TrajectoryTrackingEnv(PointMassTask())
        zeros = np.zeros((50, 2))
        with pytest.raises(RuntimeError, match="reset"):
            env.step((zeros, zeros))
        env.reset(seed=0)
        env.step((zeros, zeros))
        with pytest.raises(RuntimeError, match="reset"):
            env.step((zeros, zeros))

    @pytest.mark.parametrize("bad", [np.nan, np.inf])
    def test_non_finite_trajectory_is_flagged_and_not_simulated(self, bad):
        task = PointMassTask()
        env = TrajectoryTrackingEnv(task)
        context, info = env.reset(seed=0)
        pos = np.full((50, 2), 0.1)
        pos[7, 1] = bad
        _, ret, terminated, truncated, out = env.step({"pos": pos, "vel": np.zeros((50, 2))})
        assert out["invalid_action"] and not out["unstable"] and not out["success"]
        assert ret == task.failure_penalty == out["step_reward"][0]
        assert out["episode_length"] == 1 and terminated and not truncated
        np.testing.assert_array_equal(out["step_valid"], np.arange(50) == 0)
        np.testing.assert_array_equal(task.current_pos, np.zeros(2))  # nothing was simulated
        np.testing.assert_array_equal(
            out["step_obs"], np.broadcast_to(info["observation"], (51, 6))
        )

    def test_non_finite_state_is_unstable(self):
        class BlowsUp(PointMassTask):
            def step(self, action):
                obs, reward, terminated, truncated, info = super().step(action)
                if self._steps == 5:
                    obs = obs * np.nan
                return obs, reward, terminated, truncated, info

        env = TrajectoryTrackingEnv(BlowsUp(), failure_penalty=-123.0)
        env.reset(seed=0)
        zeros = np.zeros((50, 2))
        _, ret, terminated, truncated, out = env.step((zeros + 0.1, zeros))
        assert out["unstable"] and not out["invalid_action"] and terminated
        assert out["episode_length"] == 5 and out["step_reward"][4] == -123.0
        assert ret == pytest.approx(out["step_reward"][:4].sum() - 123.0)
        assert np.isfinite(out["step_obs"]).all()
        np.testing.assert_array_equal(out["step_obs"][5], out["step_obs"][4])

    def test_protocol_check(self):
        import gymnasium as gym

        with pytest.raises(TypeError, match="tracking_action"):
            TrajectoryTrackingEnv(gym.make("Pendulum-v1").unwrapped)
        check_trackable(PointMassTask())
        assert TrajectoryTrackingEnv(make_task("metaworld/reach-v3")).failure_penalty == -10.0
        assert DEFAULT_FAILURE_PENALTY == -50.0


class TestMetaWorldTracking:
    def test_hand_follows_smooth_trajectory(self):
        """Stated bound: the measured hand stays within 1 cm of a 10 cm min-jerk move (2.5 s)."""
        env = TrajectoryTrackingEnv(MetaWorldTask("reach-v3"))
        _, info = env.reset(seed=5)
        start = info["init_pos"]
        goal = start + np.array([0.08, 0.05, 0.04, 0.0])
        pos, vel = _min_jerk(500, env.dt, start, goal, 2.5)
        _, _, _, truncated, out = env.step({"pos": pos, "vel": vel})
        assert truncated and out["episode_length"] == 500
        hand = out["step_obs"][1:, :3]
        error = np.linalg.norm(hand - pos[:, :3], axis=1)
        assert error.max() < 0.01
        assert error[-100:].max() < 0.006  # after settling: the weld's sag only
        # the commanded hand position moves exactly as desired (steps below 1 cm)
        np.testing.assert_allclose(out["executed_pos"][:, :3], pos[:, :3], atol=1e-9)
        # the gripper DoF is the measured finger joint: it stays open under a ~0 command
        assert np.abs(out["executed_pos"][:, 3]).max() < 1e-3

    def test_unstable_simulation_ends_episode(self):
        class Corrupts(MetaWorldTask):
            def step(self, action):
                if self.env.unwrapped.curr_path_length == 10:
                    self.env.unwrapped.data.qvel[:] = 1e12
                return super().step(action)

        env = TrajectoryTrackingEnv(Corrupts("push-v3"))
        _, info = env.reset(seed=0)
        hold = np.broadcast_to(info["init_pos"], (500, 4))
        _, ret, terminated, truncated, out = env.step((hold, np.zeros((500, 4))))
        assert out["unstable"] and terminated and not truncated
        assert out["episode_length"] == 11
        assert out["step_reward"][10] == -10.0 and not out["step_reward"][11:].any()
        # the failed step repeats the last valid state, and only it terminates
        np.testing.assert_array_equal(out["step_obs"][11], out["step_obs"][10])
        np.testing.assert_array_equal(out["executed_pos"][10], out["executed_pos"][9])
        np.testing.assert_array_equal(out["step_terminated"], np.arange(500) == 10)
        assert np.isfinite(out["step_obs"]).all()
        assert ret == pytest.approx(out["step_reward"][:10].sum() - 10.0)


class TestBoxPushingTracking:
    @pytest.fixture(scope="class")
    def env(self):
        return TrajectoryTrackingEnv(make_task("box_pushing_dense"))

    def test_hold_is_exact(self, env):
        """Gravity compensation: desiring the initial posture keeps the arm there."""
        _, info = env.reset(seed=0)
        hold = np.broadcast_to(info["init_pos"], (100, 7))
        _, _, _, truncated, out = env.step((hold, np.zeros((100, 7))))
        assert truncated and out["episode_length"] == 100
        assert np.abs(out["executed_pos"] - hold).max() < 1e-3

    def test_pd_follows_smooth_move(self, env):
        """Stated bound of the reference (soft) gains: a 0.05 rad min-jerk move of every joint
        over 1.5 s is followed within 0.04 rad (measured 0.032, the original task's dynamics)."""
        _, info = env.reset(seed=0)
        start = info["init_pos"]
        pos, vel = _min_jerk(100, env.dt, start, start + 0.05, 1.5)
        _, _, _, _, out = env.step({"pos": pos, "vel": vel})
        error = np.abs(out["executed_pos"] - pos)
        assert error.max() < 0.04
        # feedback is doing the work: without it the joints would not move at all
        assert np.abs(out["executed_pos"][-1] - start).min() > 0.015  # measured 0.018
        np.testing.assert_allclose(out["executed_vel"][-1], np.zeros(7), atol=0.05)

    def test_episode_equals_manual_stepping(self, env):
        _, info = env.reset(seed=3)
        start = info["init_pos"]
        pos, vel = _min_jerk(100, env.dt, start, start - 0.1, 1.0)
        _, ret, _, _, out = env.step({"pos": pos, "vel": vel})
        ref_obs, ref_rew, ref_exec, _ = _manual_episode(make_task("box_pushing_dense"), 3, pos, vel)
        np.testing.assert_allclose(out["step_obs"], ref_obs)
        np.testing.assert_allclose(out["executed_pos"], ref_exec)
        assert ret == pytest.approx(ref_rew.sum())

    def test_seeded_resets_reproducible(self):
        env = TrajectoryTrackingEnv(make_task("box_pushing_random_init_dense"))
        a, _ = env.reset(seed=11)
        b, _ = env.reset()
        c, _ = env.reset(seed=11)
        d, _ = env.reset()
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, d)
        assert not np.array_equal(a, b)
        # with random init the box pose joins the target pose in the context
        fixed = TrajectoryTrackingEnv(make_task("box_pushing_dense"))
        assert a.shape == (env.context_mask.sum(),)
        assert env.context_mask.sum() > fixed.context_mask.sum()
