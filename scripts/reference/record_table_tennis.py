"""Record episodes of the original table tennis 4D task as the replay fixture of the tests.

Runs in a separate virtual environment holding the original's stack (it does not run on this
project's)::

    python3.11 -m venv /tmp/original && /tmp/original/bin/pip install torch==2.13.0 \
        mujoco==2.3.3 gymnasium==0.29.1 && /tmp/original/bin/pip install fancy_gym==0.3.0
    /tmp/original/bin/python scripts/reference/record_table_tennis.py \
        tests/fixtures/table_tennis_original.npz

``--episodes`` episodes of ``fancy_ProDMP/TableTennis4D-v0`` with the task's own MP settings:
reset with seed ``--seed + i``, draw the learned duration and delay uniformly inside their bounds
and the other ProDMP parameters ~ N(0, std^2), redrawn until the original's black-box wrapper
accepts the trajectory (joint limits), and keep what the wrapper reports: the desired joint
trajectory it tracked, the arm joints and the ball position after every step (the episode ends
when the ball lands or after 350 steps), the step rewards and the final game state.

Random parameters never hit the ball. ``--hit-episodes K`` adds K episodes (seeds after the
random ones) whose parameters a cross-entropy search over the original's own return found, so
that the fixture also covers the hit and the ball's flight after it.
"""

import argparse

import fancy_gym  # noqa: F401  (registers the original's ids)
import gymnasium as gym
import numpy as np

FINAL = ("hit_ball", "ball_returned_success", "land_dist_error", "is_success")


def rollout(env, seed: int, params: np.ndarray):
    env.reset(seed=seed)
    _, ret, _, _, info = env.step(params)
    return ret, info


def search_hit(env, seed: int, rng: np.random.Generator, iters: int = 25, pop: int = 32):
    """Cross-entropy search for parameters whose episode hits the ball (None if none found)."""
    mean = np.zeros(env.action_space.shape)
    mean[:2] = 1.15, 0.1
    std = np.full(env.action_space.shape, 0.7)
    std[:2] = 0.2, 0.03
    for _ in range(iters):
        samples = mean + std * rng.standard_normal((pop, len(mean)))
        samples[:, 0] = np.clip(samples[:, 0], 0.8, 1.5)
        samples[:, 1] = np.clip(samples[:, 1], 0.05, 0.15)
        scores = []
        for params in samples:
            ret, info = rollout(env, seed, params)
            if "positions" in info and np.asarray(info["hit_ball"])[-1]:
                return params
            scores.append(ret if "positions" in info else -np.inf)
        elite = samples[np.argsort(scores)[-8:]]
        mean, std = elite.mean(0), elite.std(0) + 1e-3
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--seed", type=int, default=300)
    parser.add_argument("--std", type=float, default=0.5)
    parser.add_argument("--hit-episodes", type=int, default=4)
    args = parser.parse_args()
    env = gym.make("fancy_ProDMP/TableTennis4D-v0", mp_config_override={"black_box_kwargs": {"verbose": 2}})
    rows = {k: [] for k in ("seed", "params", "init_qpos", "des_pos", "des_vel", "length", "arm_qpos",
                            "ball_pos", "step_reward", "episode_return", *FINAL)}
    episodes, seed = [], args.seed
    for _ in range(args.episodes):
        rng = np.random.default_rng(seed)
        while True:
            params = rng.normal(0.0, args.std, size=env.action_space.shape)
            params[0], params[1] = rng.uniform(0.8, 1.5), rng.uniform(0.05, 0.15)
            if "positions" in rollout(env, seed, params)[1]:
                break
        episodes.append((seed, params))
        seed += 1
    for _ in range(20 * args.hit_episodes):
        if len(episodes) == args.episodes + args.hit_episodes:
            break
        params = search_hit(env, seed, np.random.default_rng(seed))
        if params is not None:
            episodes.append((seed, params))
        seed += 1
    else:
        raise RuntimeError(f"found {len(episodes) - args.episodes} hitting episodes, wanted {args.hit_episodes}")
    for seed, params in episodes:
        env.reset(seed=seed)
        init_qpos = env.unwrapped.data.qpos.copy()
        _, ret, _, _, info = env.step(params)
        steps = len(info["step_rewards"])
        obs = np.full((350, 19), np.nan)
        obs[:steps] = np.asarray(info["step_observations"])
        rewards = np.zeros(350)
        rewards[:steps] = info["step_rewards"]
        rows["seed"].append(seed)
        rows["params"].append(params)
        rows["init_qpos"].append(init_qpos)
        rows["des_pos"].append(np.asarray(info["positions"], dtype=np.float32))
        rows["des_vel"].append(np.asarray(info["velocities"], dtype=np.float32))
        rows["length"].append(steps)
        rows["arm_qpos"].append(obs[:, :7].astype(np.float32))
        rows["ball_pos"].append(obs[:, 14:17].astype(np.float32))
        rows["step_reward"].append(rewards)
        rows["episode_return"].append(float(ret))
        for key in FINAL:
            rows[key].append(float(np.asarray(info[key])[-1]))
        print(seed, "steps", steps, "return", round(float(ret), 4), "hit", rows["hit_ball"][-1], flush=True)
    np.savez_compressed(args.out, **{k: np.asarray(v) for k, v in rows.items()})
    print("wrote", args.out)


if __name__ == "__main__":
    main()
