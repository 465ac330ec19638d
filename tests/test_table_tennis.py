"""Table tennis 4D: the model's facts, replays of the original task (fixture recorded by
scripts/reference/record_table_tennis.py: 16 episodes of random MP parameters and 4 whose
parameters hit the ball), the episodic layer's joint-limit penalty and hit-reward collection, and
the env contracts.

Replay bounds, the tightest that hold, with the measured worst case:

* until the ball first touches the arm (a link or the paddle; never, in 12 of the 20 episodes),
  the arm joints and the ball agree to 1e-6 (float32 storage; measured 1.2e-7) and the rewards
  to 1e-6;
* the ball's flight over the first 0.5 s agrees to 1e-6 in all 20 (the issue asks 2 cm);
* the original's link collision shapes are convex meshes, here their bounding boxes (see the
  model's docstring): after a ball-link contact the episodes part (measured up to 2.8 m of ball
  position and 0.2 rad of joints), and one of the 4 hitting episodes touches a box before the
  paddle and misses;
* the 3 other hitting episodes hit at the original's step; after the hit the ball stays within
  0.33 m (4.5 and 8.5 mm in two of them), the returns agree to 1e-3, the joints to 0.05 rad.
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
from torchrl_tce.envs.episodic import TrajectoryTrackingEnv
from torchrl_tce.envs.table_tennis import TABLE_TENNIS_ENV_IDS, TableTennisEnv, serve_is_valid
from torchrl_tce.envs.table_tennis.model import JOINT_POS_HIGH, JOINT_POS_LOW

FIXTURE = Path(__file__).parent / "fixtures" / "table_tennis_original.npz"
# measured on the original's compiled model (MuJoCo 2.3.3): links 1-7 and the paddle
ORIGINAL_MASSES = [5.0, 3.87494, 2.20228, 0.500168, 1.05376, 0.517974, 0.0828613, 0.28483641777725227]


@pytest.fixture(scope="module")
def original() -> dict[str, np.ndarray]:
    with np.load(FIXTURE) as data:
        return {k: data[k] for k in data.files}


def _replay(env: TableTennisEnv, rec, i: int) -> dict:
    env.reset(seed=int(rec["seed"][i]))
    np.testing.assert_array_equal(env.data.qpos, rec["init_qpos"][i])
    links = {g for g in range(env.model.ngeom) if "_collision_" in env.model.geom(g).name}
    ball = env.model.geom("ball").id
    out = {"arm": [], "ball": [], "reward": [], "link_contact": None, "hit_step": None}
    for t in range(350):
        obs, reward, terminated, truncated, info = env.step(
            env.tracking_action(rec["des_pos"][i, t], rec["des_vel"][i, t]))
        assert not truncated
        out["arm"].append(obs[:7])
        out["ball"].append(obs[14:17])
        out["reward"].append(reward)
        pairs = [{int(c.geom1), int(c.geom2)} for c in env.data.contact[: env.data.ncon]]
        if out["link_contact"] is None and any(ball in p and p & links for p in pairs):
            out["link_contact"] = t
        if out["hit_step"] is None and info["hit_ball"]:
            out["hit_step"] = t
        if terminated:
            break
    out["info"] = info
    return {k: np.array(v) if isinstance(v, list) else v for k, v in out.items()}


def test_model_matches_the_original_facts() -> None:
    env = TableTennisEnv()
    m = env.model
    np.testing.assert_allclose(m.body_mass[4:12], ORIGINAL_MASSES, rtol=1e-12)
    assert m.opt.timestep == pytest.approx(0.002) and env.frame_skip == 4 and env.dt == pytest.approx(0.008)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER and m.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    np.testing.assert_allclose(m.dof_damping[:7], [1.98, 0.55, 1.65, 0.88, 0.55, 0.11, 0.11])
    np.testing.assert_allclose(m.dof_armature, 0.0)
    np.testing.assert_allclose(m.actuator_gear[:, 0], [150, 125, 40, 60, 5, 5, 2])
    np.testing.assert_allclose(m.jnt_range[:7], np.stack([JOINT_POS_LOW, JOINT_POS_HIGH], 1))
    ball = m.geom("ball")
    assert float(m.body_mass[m.body("ball").id]) == pytest.approx(0.1) and int(ball.priority[0]) == 1
    np.testing.assert_allclose(ball.solref, [0.1, 0.03])
    np.testing.assert_allclose(m.geom("bat").solimp[:3], [1, 1, 0])


def test_replays_match_the_original(original) -> None:
    env = TableTennisEnv()
    exact, link_contacts, hits = 0, 0, 0
    for i in range(len(original["seed"])):
        run = _replay(env, original, i)
        n = min(len(run["arm"]), int(original["length"][i]))
        ball_ref, arm_ref = original["ball_pos"][i], original["arm_qpos"][i]
        np.testing.assert_allclose(run["ball"][:62], ball_ref[:62], atol=1e-6)  # the first 0.5 s
        # exact up to the first contact of the ball with the arm (a link or the paddle)
        contacts = [t for t in (run["link_contact"], run["hit_step"]) if t is not None]
        clean = min(contacts) if contacts else n
        np.testing.assert_allclose(run["arm"][:clean], arm_ref[:clean], atol=1e-6)
        np.testing.assert_allclose(run["ball"][:clean], ball_ref[:clean], atol=1e-6)
        np.testing.assert_allclose(run["reward"][:clean], original["step_reward"][i][:clean], atol=1e-6)
        if run["link_contact"] is not None:
            link_contacts += 1
            continue
        if original["hit_ball"][i]:
            hits += 1
            assert run["info"]["hit_ball"]
            assert abs(len(run["arm"]) - original["length"][i]) <= 2
            assert run["reward"].sum() == pytest.approx(original["episode_return"][i], abs=1e-3)
            np.testing.assert_allclose(run["arm"][:n], arm_ref[:n], atol=0.05)
            np.testing.assert_allclose(run["ball"][:n], ball_ref[:n], atol=0.35)
        else:
            exact += 1
            assert len(run["arm"]) == original["length"][i]
            assert run["info"]["land_dist_error"] == pytest.approx(original["land_dist_error"][i], abs=1e-6)
    assert (exact, hits, link_contacts) == (12, 3, 5)


def _simulated_landing(env: TableTennisEnv, state: np.ndarray) -> np.ndarray | None:
    """Where the served ball first touches the table (None: it never does)."""
    m, d = env.model, env.data
    mujoco.mj_resetData(m, d)
    d.qpos[:7] = [1.5, 0, 0, 0, 0, 0, 0]  # arm swung out of the way
    d.qpos[7:10], d.qvel[7:10] = state[:3], state[3:]
    mujoco.mj_forward(m, d)
    table, ball = m.geom("table_tennis_table").id, m.geom("ball").id
    for _ in range(1500):
        mujoco.mj_step(m, d)
        if any({int(c.geom1), int(c.geom2)} == {table, ball} for c in d.contact[: d.ncon]):
            return d.xpos[m.body("ball").id].copy()
    return None


def test_serve_check_agrees_with_the_simulated_flight() -> None:
    """Valid serves land on the robot's half of the table. The check's lateral band (+-0.6 m, the
    original's) is narrower than the table (+-0.7625 m): the rejected serves of the sample start
    outside it and land outside it. A serve into the net is rejected and does not reach the
    robot's half."""
    env = TableTennisEnv()

    def on_robot_half(landing):
        return landing is not None and 0.0 < landing[0] < 1.37 and abs(landing[1]) < 0.7625

    rng = np.random.default_rng(0)
    valid, rejected = [], []
    for _ in range(60):
        state = np.array([rng.uniform(-1.0, -0.2), rng.uniform(-0.65, 0.65), 1.75, 2.5, 0, 0.5])
        (valid if serve_is_valid(state) else rejected).append((state, _simulated_landing(env, state)))
    assert len(valid) > 10 and all(on_robot_half(landing) for _, landing in valid)
    assert len(rejected) > 5
    for state, landing in rejected:
        assert abs(state[1]) > 0.6 and landing is not None and abs(landing[1]) > 0.6, (state, landing)
    into_net = np.array([-0.9, 0.0, 1.75, 1.0, 0.0, 0.0])
    assert not serve_is_valid(into_net)
    assert not on_robot_half(_simulated_landing(env, into_net))


def test_invalid_steps_are_penalised_from_the_first_one_on() -> None:
    env = TrajectoryTrackingEnv(TableTennisEnv())
    plain = TrajectoryTrackingEnv(TableTennisEnv(), invalid_trajectory="none")
    pos = np.tile([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 1.5], (350, 1))
    pos[100:110, 1] = 2.3  # 0.3 rad past the shoulder pitch limit for 10 steps
    vel = np.zeros_like(pos)
    env.reset(seed=5)
    plain.reset(seed=5)
    _, _, _, _, info = env.step({"pos": pos, "vel": vel})
    _, _, _, _, plain_info = plain.step({"pos": pos, "vel": vel})
    length = info["episode_length"]
    assert length == plain_info["episode_length"] > 110
    rewards, plain_rewards = info["step_reward"], plain_info["step_reward"]
    np.testing.assert_array_equal(rewards[:100], plain_rewards[:100])
    np.testing.assert_allclose(rewards[100:110], -0.3 / 7)
    np.testing.assert_array_equal(rewards[110:length], 0.0)  # back within the limits: 0, sticky
    assert plain_rewards[length - 1] > 0  # the game's own end reward, replaced above


def test_episode_penalty_rejects_invalid_trajectories_without_simulating() -> None:
    """The black-box rule (official BBRL): an invalid trajectory is one penalised step, the
    penalty the mean violation over all T x D desired positions; valid ones run as usual."""
    env = TrajectoryTrackingEnv(TableTennisEnv(), invalid_trajectory="episode_penalty")
    plain = TrajectoryTrackingEnv(TableTennisEnv(), invalid_trajectory="none")
    pos = np.tile([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 1.5], (350, 1))
    vel = np.zeros_like(pos)
    bad = pos.copy()
    bad[100:110, 1] = 2.3  # 0.3 rad past the shoulder pitch limit (2.0) for 10 steps
    bad[0:4, 4] = -5.0  # 0.2 rad below the wrist's limit (-4.8) for 4 steps
    env.reset(seed=5)
    _, ret, terminated, truncated, info = env.step({"pos": bad, "vel": vel})
    assert ret == pytest.approx(-(0.3 * 10 + 0.2 * 4) / (350 * 7))
    assert (terminated, truncated, info["episode_length"], info["invalid_action"]) == (True, False, 1, True)
    assert not info["success"] and all(np.isnan(v) for v in info["metrics"].values())
    assert env.task.data.time == 0.0  # nothing was simulated
    np.testing.assert_array_equal(info["step_obs"][1], info["step_obs"][0])

    env.reset(seed=5)
    plain.reset(seed=5)
    _, ret, _, _, info = env.step({"pos": pos, "vel": vel})
    _, plain_ret, _, _, plain_info = plain.step({"pos": pos, "vel": vel})
    assert info["episode_length"] == plain_info["episode_length"] > 1 and not info["invalid_action"]
    np.testing.assert_array_equal(info["step_reward"], plain_info["step_reward"])

    torchrl_env = make_env("table_tennis_4d", invalid_trajectory="episode_penalty", seed=5)
    td = torchrl_env.reset()
    td["action", "pos"] = torch.as_tensor(bad, dtype=torch.float32)
    td["action", "vel"] = torch.zeros(350, 7)
    out = torchrl_env.step(td)["next"]
    assert float(out["reward"]) == pytest.approx(-(0.3 * 10 + 0.2 * 4) / (350 * 7), rel=1e-5)
    assert bool(out["invalid_action"]) and int(out["episode_length"]) == 1
    with pytest.raises(ValueError, match="invalid_trajectory must be one of"):
        TrajectoryTrackingEnv(TableTennisEnv(), invalid_trajectory="skip")
    with pytest.raises(ValueError, match="mode='episodic' only"):
        make_env("table_tennis_4d", mode="step", invalid_trajectory="none")


def test_a_learned_timing_outside_its_bounds_is_an_invalid_trajectory() -> None:
    """The black-box rule adds 3 x the timing's distance outside its bounds to the penalty;
    the per-step rule refuses such a trajectory and "none" simulates it."""
    pos = np.tile([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 1.5], (350, 1))
    vel = np.zeros_like(pos)
    bad = pos.copy()
    bad[100:110, 1] = 2.3
    env = TrajectoryTrackingEnv(TableTennisEnv(), invalid_trajectory="episode_penalty")
    for trajectory, joints in ((pos, 0.0), (bad, 3.0 / 2450)):
        env.reset(seed=1)
        _, ret, _, _, info = env.step({"pos": trajectory, "vel": vel, "timing_violation": 0.25})
        assert ret == pytest.approx(-(3.0 * 0.25 + joints)) and info["episode_length"] == 1
    env.reset(seed=1)
    with pytest.raises(ValueError, match="timing_violation must be a finite value >= 0"):
        env.step({"pos": pos, "vel": vel, "timing_violation": -0.1})
    stepwise = TrajectoryTrackingEnv(TableTennisEnv())
    stepwise.reset(seed=1)
    with pytest.raises(ValueError, match="episode_penalty"):
        stepwise.step({"pos": pos, "vel": vel, "timing_violation": 0.25})
    plain = TrajectoryTrackingEnv(TableTennisEnv(), invalid_trajectory="none")
    plain.reset(seed=1)
    assert plain.step({"pos": pos, "vel": vel, "timing_violation": 0.25})[4]["episode_length"] > 1

    learned = make_env("table_tennis_4d", invalid_trajectory="episode_penalty", learned_timing=True)
    assert learned.full_action_spec["action", "timing_violation"].shape == (1,)
    assert ("action", "timing_violation") not in make_env("table_tennis_4d").full_action_spec.keys(True)


def test_bbrl_learns_its_timing_into_the_bounds(tmp_path) -> None:
    """BBRL with a learned duration and delay (initially far below their bounds, so every
    trajectory is rejected): the penalty moves the mean timing into the bounds. Over 18
    iterations the violation fell to 0.04-0.15 of its start in seeds 0-9 (over 12, seed 0 kept
    0.46)."""
    from torchrl_tce.trainers import TCETrainer, load_config

    cfg = load_config("configs/bbrl_cov_table_tennis_learned_timing.yaml", [
        f"log.out_dir={tmp_path}", "log.progress_bar=false", "log.logger=none", "env.num_workers=0",
        "train.episodes_per_iter=32", "train.total_env_steps=172800", "policy.epochs=20",
        "critic.epochs=10", "projection.eps_mean=0.5", "policy.lr=1e-3", "policy.init_std=0.3", "eval.every_iters=0", "eval.final_episodes=0"])
    trainer = TCETrainer(cfg)  # the episodic trainer runs BBRL too
    env = make_env("table_tennis_rnd_init", seed=3)
    contexts = torch.stack([env.reset()["observation"] for _ in range(16)])

    def mean_violation() -> float:
        with torch.no_grad():
            loc, _ = trainer.policy_net(contexts)
        return float(trainer.prodmp.timing_violation(loc).mean())

    before = mean_violation()
    history = trainer.train()
    assert before > 0.8  # tau and delay start near 0: below 0.8 and 0.05
    assert mean_violation() < 0.3 * before
    assert history[-1]["train_return"] > history[0]["train_return"] + 1.0


def test_hit_rewards_are_collected_on_the_hit_step(original) -> None:
    i = int(np.flatnonzero(original["hit_ball"])[1])
    env = TrajectoryTrackingEnv(TableTennisEnv())
    env.reset(seed=int(original["seed"][i]))
    pos, vel = original["des_pos"][i].astype(float), original["des_vel"][i].astype(float)
    _, ret, terminated, _, info = env.step({"pos": pos, "vel": vel})
    run = _replay(TableTennisEnv(), original, i)
    hit = run["hit_step"]
    assert terminated
    rewards = info["step_reward"]
    assert rewards[hit] == pytest.approx(run["reward"][hit:].sum())
    assert not rewards[hit + 1:].any() and not rewards[:hit].any()
    assert ret == pytest.approx(run["reward"].sum())
    assert info["metrics"]["hit_ball"] == 1.0


@pytest.mark.parametrize("corruption", ["nan_velocity", "huge_velocity"])
def test_unstable_simulation_ends_the_episode_flagged(corruption: str) -> None:
    """A blow-up that MuJoCo answers with a warning and a silent reset of the state (forced
    here at the arm's base joint, where a training run saw one) ends the episode with the
    penalty and ``unstable``, in the step info and in the episodic layer's summary."""
    env = TableTennisEnv()
    env.reset(seed=0)
    env.data.qvel[0] = np.nan if corruption == "nan_velocity" else 1e12
    obs, reward, terminated, truncated, info = env.step(np.zeros(7))
    w = mujoco.mjtWarning
    assert sum(env.data.warning[k].number for k in (w.mjWARN_BADQACC, w.mjWARN_BADQVEL)) >= 1
    assert (reward, terminated, truncated) == (-25.0, True, False)
    assert info["unstable"] and not info["invalid_action"] and not info["is_success"]
    assert np.isfinite(obs).all()
    env.reset(seed=0)  # the env recovers
    _, reward, terminated, _, info = env.step(np.zeros(7))
    assert (reward, terminated, info["unstable"]) == (0.0, False, False)

    class BlowsUpAtStep40(TableTennisEnv):
        def step(self, action):
            if self._steps == 40:
                self.data.qvel[0] = 1e12
            return super().step(action)

    episodic = TrajectoryTrackingEnv(BlowsUpAtStep40())
    episodic.reset(seed=0)
    pos = np.tile([0.0, 0.0, 0.0, 1.5, 0.0, 0.0, 1.5], (350, 1))
    _, ret, terminated, _, out = episodic.step({"pos": pos, "vel": np.zeros_like(pos)})
    assert out["unstable"] and terminated and out["episode_length"] == 41
    # the penalty is the episode's only reward (this pose is inside the joint limits, and the
    # game's reward comes at the episode's end), and the failed step repeats the last state
    assert out["step_reward"][40] == -25.0 and ret == -25.0 and not out["step_reward"][:40].any()
    np.testing.assert_array_equal(out["step_obs"][41], out["step_obs"][40])


def test_gymnasium_and_torchrl_contracts() -> None:
    assert set(TABLE_TENNIS_ENV_IDS) == {"torchrl_tce/TableTennis4D-v0", "torchrl_tce/TableTennisRndInit-v0"}
    for env_id, random_init in zip(TABLE_TENNIS_ENV_IDS, (False, True)):
        made = gym.make(env_id)
        assert made.unwrapped.random_init == random_init and made.spec.max_episode_steps == 350
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # infinite observation bounds are intended
            check_env(made.unwrapped, skip_render_check=True)
        made.close()
    for mode in ("episodic", "step"):
        check_env_specs(make_env("table_tennis_rnd_init", mode=mode))
    fixed, perturbed = TableTennisEnv(), TableTennisEnv(random_init=True)
    starts = []
    for seed in range(20):
        obs_fixed, _ = fixed.reset(seed=seed)
        obs, _ = perturbed.reset(seed=seed)
        np.testing.assert_array_equal(obs[14:], obs_fixed[14:])  # same serve and goal
        np.testing.assert_array_equal(obs_fixed[:7], [0, 0, 0, 1.5, 0, 0, 1.5])
        starts.append(obs[:7])
        assert -1.0 <= obs[14] <= -0.2 and -1.0 <= obs[17] <= -0.2 and abs(obs[18]) <= 0.65
    offsets = np.abs(np.array(starts) - [0, 0, 0, 1.5, 0, 0, 1.5])
    widths = JOINT_POS_HIGH - JOINT_POS_LOW
    assert bool((offsets <= 0.1 * widths + 1e-12).all()) and bool((offsets.max(0) > 0.05 * widths).all())
    np.testing.assert_array_equal(fixed.context_mask.nonzero()[0], [14, 15, 17, 18])
    _, reward, terminated, _, info = fixed.step(np.full(7, np.nan))
    assert terminated and info["invalid_action"] and reward == -25.0


def test_rgb_array_rendering_offscreen() -> None:
    script = textwrap.dedent(
        """
        import numpy as np
        from torchrl_tce.envs.table_tennis import TableTennisEnv
        env = TableTennisEnv(render_mode="rgb_array", width=96, height=64)
        env.reset(seed=0)
        a = env.render()
        for _ in range(40):
            env.step(np.ones(7))
        b = env.render()
        env.close()
        assert a.shape == (64, 96, 3) and a.dtype == np.uint8, (a.shape, a.dtype)
        assert a.std() > 10.0, a.std()
        assert np.abs(a.astype(int) - b.astype(int)).sum() > 1000
        print("RENDER_OK")
        """
    )
    check_offscreen_rendering(script)


def test_a_shorter_episode_truncates_without_the_games_reward(original):
    """The paper's runs stop after 300 steps: a ball still in play then earns nothing, where the
    game's own end at step 350 pays its reward (the first recorded episode lasts 350 steps)."""
    i = int(np.flatnonzero(original["length"] == 350)[0])
    pos, vel = original["des_pos"][i], original["des_vel"][i]
    runs = {}
    for steps in (350, 300):
        env = TableTennisEnv(max_episode_steps=steps)
        env.reset(seed=int(original["seed"][i]))
        arm, rewards = [], []
        for t in range(350):
            obs, reward, terminated, truncated, _ = env.step(env.tracking_action(pos[t], vel[t]))
            arm.append(obs[:7])
            rewards.append(reward)
            if terminated or truncated:
                break
        runs[steps] = (np.array(arm), np.array(rewards), terminated, truncated)
    full_arm, full_rewards, full_terminated, full_truncated = runs[350]
    short_arm, short_rewards, short_terminated, short_truncated = runs[300]
    # the full episode is the original's: the same joints until the ball touches a link box (step
    # 129, see the module docstring), then within 2e-3 rad; its only reward is the game's end, on
    # the original's step, 2.9% from the original's (the landing point moved with the contact)
    assert (len(full_rewards), full_terminated, full_truncated) == (350, True, False)
    np.testing.assert_allclose(full_arm[:129], original["arm_qpos"][i][:129], atol=1e-6)
    np.testing.assert_allclose(full_arm, original["arm_qpos"][i], atol=2e-3)
    np.testing.assert_array_equal(np.flatnonzero(full_rewards), [349])
    np.testing.assert_array_equal(np.flatnonzero(original["step_reward"][i]), [349])
    assert full_rewards[-1] == pytest.approx(original["step_reward"][i][-1], rel=0.03)
    # the short one is the same episode cut at step 300, truncated, and earns nothing
    assert (len(short_rewards), short_terminated, short_truncated) == (300, False, True)
    np.testing.assert_array_equal(short_arm, full_arm[:300])
    np.testing.assert_array_equal(short_rewards, full_rewards[:300])
    assert not short_rewards.any()
    episodic = make_env("table_tennis_4d", max_episode_steps=300)
    assert episodic.horizon == 300
    with pytest.raises(ValueError, match="max_episode_steps"):
        TableTennisEnv(max_episode_steps=400)
