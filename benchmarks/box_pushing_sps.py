"""Raw single-process speed of the box pushing env against bare MuJoCo on the same model.

Prints env steps per second for:

* ``env.step`` with random actions (resetting every 100 steps, reset cost included),
* baseline: bare ``mj_step(model, data, nstep=10)`` with the same actions and the bias
  compensation computed once per env step (no rewards, no observation, no checks),
* the bare per-substep bias-compensation loop (``mj_step2`` / ``mj_step1``) the env runs,
* a random-init reset (the inverse kinematics that places the arm above the box), in ms and
  against the 100 env steps of one episode.

The first three replay the same random actions from the same start state, resetting every 100
steps.

Run: ``OMP_NUM_THREADS=1 python benchmarks/box_pushing_sps.py``
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from torchrl_tce.envs.box_pushing import BoxPushingEnv


def _rate(fn, steps: int, repeats: int = 5) -> float:
    """Best of ``repeats`` timings (the least disturbed by other processes)."""
    fn(10)  # warm up
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        fn(steps)
        best = max(best, steps / (time.perf_counter() - start))
    return best


def main(steps: int = 2000) -> None:
    env = BoxPushingEnv(reward_type="dense")
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps + 10, 7))

    def env_steps(n: int) -> None:
        env.reset(seed=0)
        for i in range(n):
            _, _, terminated, truncated, _ = env.step(actions[i])
            if terminated or truncated:
                env.reset()

    model = env.model
    data = mujoco.MjData(model)
    env.reset(seed=0)
    start_qpos = env.data.qpos.copy()
    start_mocap = env.data.mocap_pos.copy()
    limits = np.array([90.0] * 4 + [12.0] * 3)

    def restart() -> None:
        mujoco.mj_resetData(model, data)
        data.qpos[:] = start_qpos
        data.mocap_pos[:] = start_mocap
        mujoco.mj_forward(model, data)

    def bare_steps(n: int) -> None:
        restart()
        for i in range(n):
            data.ctrl[:] = np.clip(10 * actions[i] + data.qfrc_bias[:7], -limits, limits)
            mujoco.mj_step(model, data, nstep=10)
            if i % 100 == 99:
                restart()

    def bare_substep_loop(n: int) -> None:
        restart()
        for i in range(n):
            torque = 10 * actions[i]
            for _ in range(10):
                data.ctrl[:] = np.clip(torque + data.qfrc_bias[:7], -limits, limits)
                mujoco.mj_step2(model, data)
                mujoco.mj_step1(model, data)
            if i % 100 == 99:
                restart()

    random_init_env = BoxPushingEnv(reward_type="dense", random_init=True)

    def random_init_resets(n: int) -> None:
        for i in range(n):
            random_init_env.reset(seed=i)

    env_rate = _rate(env_steps, steps)
    bare_rate = _rate(bare_steps, steps)
    loop_rate = _rate(bare_substep_loop, steps)
    env_rate = max(env_rate, _rate(env_steps, steps))  # interleaved second pass
    bare_rate = max(bare_rate, _rate(bare_steps, steps))
    reset_rate = _rate(random_init_resets, 50)
    print(f"env.step (random actions, resets)   : {env_rate:9.0f} steps/s")
    print(f"bare mj_step nstep=10 (baseline)    : {bare_rate:9.0f} steps/s")
    print(f"bare step2/step1 substep loop       : {loop_rate:9.0f} steps/s")
    print(f"env / baseline                      : {env_rate / bare_rate:9.2f}")
    print(f"substep loop / baseline             : {loop_rate / bare_rate:9.2f}")
    print(f"random-init reset (IK)              : {1e3 / reset_rate:9.1f} ms")
    print(f"reset / 100 env.step                : {env_rate / (100 * reset_rate):9.2f}")


if __name__ == "__main__":
    main()
