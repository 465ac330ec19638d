"""Record episodes of the original box pushing task as the replay fixture of the tests.

Runs in a separate virtual environment holding the original's stack (it does not run on this
project's)::

    python3.11 -m venv /tmp/original && /tmp/original/bin/pip install torch==2.13.0 \
        mujoco==2.3.3 gymnasium==0.29.1 && /tmp/original/bin/pip install fancy_gym==0.3.0
    /tmp/original/bin/python scripts/reference/record_box_pushing.py \
        tests/fixtures/box_pushing_original.npz

For every reward variant, ``--episodes`` episodes: reset with seed ``--seed + i``, draw ProDMP
parameters ~ N(0, 0.7^2) (TCE's box-pushing MP settings, docs/design.md §8) until the original's
black-box wrapper accepts the trajectory, and keep what the wrapper reports: the desired joint
positions / velocities it tracked, the step observations and the step rewards.
"""

import argparse

import fancy_gym  # noqa: F401  (registers the original's ids)
import gymnasium as gym
import numpy as np

VARIANTS = ("Dense", "RandomInitDense", "TemporalSparse", "TemporalSpatialSparse",
            "RandomInitTemporalSparse")
TCE_MP = {
    "trajectory_generator_kwargs": {"weights_scale": 0.3, "goal_scale": 0.3,
                                    "auto_scale_basis": True, "relative_goal": False,
                                    "disable_goal": False},
    "basis_generator_kwargs": {"num_basis": 8, "basis_bandwidth_factor": 3, "alpha": 10},
    "phase_generator_kwargs": {"alpha_phase": 3, "tau": 2.0},
    "black_box_kwargs": {"verbose": 2},
}


def record(variant: str, episodes: int, seed0: int, std: float) -> dict[str, np.ndarray]:
    env = gym.make(f"fancy_ProDMP/BoxPushing{variant}-v0", mp_config_override=TCE_MP)
    rows = {k: [] for k in ("seed", "des_pos", "des_vel", "step_obs", "step_reward",
                            "success", "episode_return")}
    for i in range(episodes):
        seed = seed0 + i
        rng = np.random.default_rng(seed)
        while True:
            env.reset(seed=seed)
            params = rng.normal(0.0, std, size=env.action_space.shape)
            _, ret, _, _, info = env.step(params)
            if "positions" in info:
                break
        steps = len(info["step_rewards"])
        if steps != 100:
            raise RuntimeError(f"{variant} seed {seed}: episode of {steps} steps")
        rows["seed"].append(seed)
        rows["des_pos"].append(np.asarray(info["positions"])[:steps])
        rows["des_vel"].append(np.asarray(info["velocities"])[:steps])
        rows["step_obs"].append(np.asarray(info["step_observations"], dtype=np.float32))
        rows["step_reward"].append(np.asarray(info["step_rewards"]))
        rows["success"].append(bool(np.asarray(info["is_success"])[-1]))
        rows["episode_return"].append(float(ret))
        print(variant, seed, "return", round(float(ret), 2), flush=True)
    return {f"{variant}/{k}": np.asarray(v) for k, v in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--std", type=float, default=0.7)
    args = parser.parse_args()
    arrays = {}
    for variant in VARIANTS:
        arrays.update(record(variant, args.episodes, args.seed, args.std))
    np.savez_compressed(args.out, variants=np.array(VARIANTS), **arrays)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
