"""Record episodes of the original hopper jump task as the replay fixture of the tests.

Runs in a separate virtual environment holding the original's stack (it does not run on this
project's)::

    python3.11 -m venv /tmp/original && /tmp/original/bin/pip install torch==2.13.0 \
        mujoco==2.3.3 gymnasium==0.29.1 && /tmp/original/bin/pip install fancy_gym==0.3.0
    /tmp/original/bin/python scripts/reference/record_hopper_jump.py \
        tests/fixtures/hopper_jump_original.npz

For both reward variants and every parameter scale in ``--stds``, ``--episodes`` episodes: reset
with seed ``--seed + i``, draw ProDMP parameters ~ N(0, std^2) with TCE's hopper-jump MP settings
(docs/design.md §8: 3 basis functions + goal per joint, tau 0.8, alpha 10, bandwidth factor 3,
weights and goal scale 1, absolute goal) and keep what the original's black-box wrapper reports:
the desired joint trajectory it tracked, the root and joint positions after every step, the step
rewards and the final jump measures.
"""

import argparse

import fancy_gym  # noqa: F401  (registers the original's ids)
import gymnasium as gym
import numpy as np

VARIANTS = ("HopperJumpSparse", "HopperJump")
TCE_MP = {
    "trajectory_generator_kwargs": {"weights_scale": 1.0, "goal_scale": 1.0,
                                    "auto_scale_basis": True, "relative_goal": False,
                                    "disable_goal": False},
    "basis_generator_kwargs": {"num_basis": 3, "basis_bandwidth_factor": 3, "alpha": 10},
    "phase_generator_kwargs": {"alpha_phase": 3, "tau": 0.8},
    "black_box_kwargs": {"verbose": 2},
}
FINAL = ("max_height", "goal_dist", "contact_dist")


def record(variant: str, episodes: int, seed0: int, std: float) -> dict[str, np.ndarray]:
    env = gym.make(f"fancy_ProDMP/{variant}-v0", mp_config_override=TCE_MP)
    rows = {k: [] for k in ("seed", "params", "init_qpos", "des_pos", "des_vel", "qpos",
                            "step_reward", "episode_return", *FINAL)}
    for i in range(episodes):
        seed = seed0 + i
        rng = np.random.default_rng(seed)
        env.reset(seed=seed)
        rows["init_qpos"].append(env.unwrapped.data.qpos.copy())
        params = rng.normal(0.0, std, size=env.action_space.shape)
        _, ret, _, _, info = env.step(params)
        steps = len(info["step_rewards"])
        if steps != 250:
            raise RuntimeError(f"{variant} seed {seed}: episode of {steps} steps")
        rows["seed"].append(seed)
        rows["params"].append(params)
        rows["des_pos"].append(np.asarray(info["positions"]))
        rows["des_vel"].append(np.asarray(info["velocities"]))
        rows["qpos"].append(np.asarray(info["step_observations"])[:, :6].astype(np.float32))
        rows["step_reward"].append(np.asarray(info["step_rewards"]))
        rows["episode_return"].append(float(ret))
        for key in FINAL:
            rows[key].append(float(np.asarray(info[key])[-1]))
        print(variant, std, seed, "return", round(float(ret), 2), "max height",
              round(rows["max_height"][-1], 3), flush=True)
    return {f"{variant}/std{std:g}/{k}": np.asarray(v) for k, v in rows.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out")
    parser.add_argument("--episodes", type=int, default=12)
    parser.add_argument("--seed", type=int, default=200)
    parser.add_argument("--stds", type=float, nargs="+", default=[1.0, 3.0])
    args = parser.parse_args()
    arrays = {}
    for variant in VARIANTS:
        for std in args.stds:
            arrays.update(record(variant, args.episodes, args.seed, std))
    np.savez_compressed(args.out, variants=np.array(VARIANTS), stds=np.array(args.stds),
                        **arrays)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
