"""Control steps per second: raw per-step stepping vs the trajectory-tracking episode path.

For each task, one smooth desired trajectory is tracked once to record the per-step
actions its controller sends; the raw paths then replay exactly those actions with
``task.step`` (same number of control steps, same states), the episodic paths execute the
trajectory with :class:`~torchrl_tce.envs.TrajectoryTrackingEnv` (one ``step()`` per
episode, controller evaluated in the loop). Every measured episode includes its reset.

Paths:

- single process: raw gymnasium loop | episodic gymnasium layer | episodic TorchRL env
  (``EpisodicEnv``, tensors in and out) | TorchRL step env (``GymWrapper``, for reference).
- 2 worker processes: gymnasium ``AsyncVectorEnv`` of the raw task (one IPC round per control
  step) | TorchRL ``ParallelEnv`` of the episodic env (one IPC round per episode) | TorchRL
  ``ParallelEnv`` of the step env (for reference).

Single-process paths are timed in process CPU time (``[cpu]``, robust to other processes on
a shared machine) and in wall time (``[wall]``); worker paths in wall time. The overheads
printed are medians over back-to-back (raw, episodic) episode pairs of
``episodic time / raw time`` (target: at most 1.10), robust to a machine shared with other
work; the best-of-repeats rates are printed too.

Run: ``python benchmarks/bench_envs.py [--episodes N] [--tasks box_pushing_dense ...]``.
"""

from __future__ import annotations

import argparse
import functools
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from torchrl.envs import ParallelEnv  # noqa: E402

from torchrl_tce.envs import TrajectoryTrackingEnv, make_env, make_task  # noqa: E402

SEED = 0


def smooth_trajectory(env: TrajectoryTrackingEnv, init_pos: np.ndarray):
    """A reachable min-jerk move of every tracked DoF over 60% of the episode."""
    T, dt = env.horizon, env.dt
    t = np.arange(1, T + 1) * dt
    duration = 0.6 * T * dt
    s = np.clip(t / duration, 0.0, 1.0)[:, None]
    offset = np.full(env.num_dof, 0.1 if env.num_dof > 4 else 0.05)
    pos = init_pos + (10 * s**3 - 15 * s**4 + 6 * s**5) * offset
    vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration * offset * (t[:, None] < duration)
    # representable in float32, so that the TorchRL paths simulate exactly the same states
    return pos.astype(np.float32).astype(np.float64), vel.astype(np.float32).astype(np.float64)


def record_actions(task_name: str):
    """Track the trajectory once and return (trajectory, the controller's step actions)."""
    task = make_task(task_name)
    actions = []
    step = task.step

    def recording_step(action):
        actions.append(np.array(action, copy=True))
        return step(action)

    task.step = recording_step
    env = TrajectoryTrackingEnv(task)
    _, info = env.reset(seed=SEED)
    pos, vel = smooth_trajectory(env, info["init_pos"])
    env.step({"pos": pos, "vel": vel})
    return pos, vel, np.array(actions)


CLOCKS = {"cpu": time.process_time, "wall": time.perf_counter}


def best_rates(paths: dict, repeats: int) -> dict[str, float]:
    """Best-of-``repeats`` control steps per second of every path, measured interleaved.

    ``paths`` maps a label to ``(run, episodes, control_steps_per_episode, clock)``; each
    round times every path once, so slow drifts of a shared machine hit all paths alike.
    Single-process paths use the process CPU time (robust to other processes on the
    machine), worker paths the wall time (their work happens in other processes).
    """
    for run, *_ in paths.values():
        run(1)  # warm up
    rates = {label: 0.0 for label in paths}
    for _ in range(repeats):
        for label, (run, episodes, steps, clock) in paths.items():
            now = CLOCKS[clock]
            start = now()
            run(episodes)
            rate = episodes * steps / (now() - start)
            rates[label] = max(rates[label], rate)
    return rates


def paired_overhead(raw_run, episodic_run, pairs: int, clock: str) -> float:
    """Median over ``pairs`` of (episodic episode time / raw episode time), timed back to back.

    Adjacent episodes share the machine's load, so the ratio of a pair is far less noisy
    than ratios of separately measured rates; the order inside a pair alternates.
    """
    now = CLOCKS[clock]
    ratios = []
    for index in range(pairs):
        times = {}
        order = (raw_run, episodic_run) if index % 2 else (episodic_run, raw_run)
        for run in order:
            start = now()
            run(1)
            times[run] = now() - start
        ratios.append(times[episodic_run] / times[raw_run])
    return statistics.median(ratios)


def bench_task(
    task_name: str, episodes: int, repeats: int, workers: int, pairs: int
) -> tuple[dict[str, float], dict[str, float]]:
    pos, vel, actions = record_actions(task_name)
    T = len(actions)
    reference_episodes = max(1, episodes // 4)
    trajectory = {"pos": pos, "vel": vel}
    td_action = {
        "pos": torch.as_tensor(pos, dtype=torch.float32),
        "vel": torch.as_tensor(vel, dtype=torch.float32),
    }
    step_actions = torch.as_tensor(actions, dtype=torch.float32)

    task = make_task(task_name)
    tracking = TrajectoryTrackingEnv(make_task(task_name))
    torch_env = make_env(task_name)
    step_env = make_env(task_name, mode="step")
    vector = gym.vector.AsyncVectorEnv([functools.partial(make_task, task_name)] * workers)
    parallel = ParallelEnv(workers, functools.partial(make_env, task_name))
    parallel_step = ParallelEnv(workers, functools.partial(make_env, task_name, mode="step"))
    batched_actions = np.repeat(actions[:, None], workers, axis=1)
    parallel_action = {key: value.expand(workers, *value.shape) for key, value in td_action.items()}
    parallel_step_actions = step_actions[:, None].expand(T, workers, step_actions.shape[-1])

    def raw(n):
        for _ in range(n):
            task.reset(seed=SEED)
            for action in actions:
                task.step(action)

    def episodic_gym(n):
        for _ in range(n):
            tracking.reset(seed=SEED)
            tracking.step(trajectory)

    def episodic_loop(env, action):
        """One TorchRL step per episode (a single env or a ParallelEnv)."""

        def run(n):
            for _ in range(n):
                env.set_seed(SEED)
                td = env.reset()
                td["action"] = action
                env.step(td)

        return run

    def step_loop(env, actions):
        """T TorchRL steps per episode (the per-step reference path)."""

        def run(n):
            for _ in range(n):
                env.set_seed(SEED)
                td = env.reset()
                for action in actions:
                    td["action"] = action
                    td = env.step(td)["next"]

        return run

    episodic_torchrl = episodic_loop(torch_env, td_action)
    step_torchrl = step_loop(step_env, step_actions)

    def raw_vector(n):
        for _ in range(n):
            vector.reset(seed=SEED)
            for action in batched_actions:
                vector.step(action)

    episodic_parallel = episodic_loop(parallel, parallel_action)
    step_parallel = step_loop(parallel_step, parallel_step_actions)

    paths = {
        "raw gym loop [cpu]": (raw, episodes, T, "cpu"),
        "episodic gym layer [cpu]": (episodic_gym, episodes, T, "cpu"),
        "episodic TorchRL env [cpu]": (episodic_torchrl, episodes, T, "cpu"),
        "TorchRL step env (ref) [cpu]": (step_torchrl, reference_episodes, T, "cpu"),
        "raw gym loop [wall]": (raw, episodes, T, "wall"),
        "episodic TorchRL env [wall]": (episodic_torchrl, episodes, T, "wall"),
        f"raw AsyncVectorEnv x{workers} [wall]": (raw_vector, episodes, T * workers, "wall"),
        f"episodic ParallelEnv x{workers} [wall]": (
            episodic_parallel,
            episodes,
            T * workers,
            "wall",
        ),
        f"TorchRL step ParallelEnv x{workers} (ref) [wall]": (
            step_parallel,
            reference_episodes,
            T * workers,
            "wall",
        ),
    }
    try:
        rates = best_rates(paths, repeats)
        overheads = {
            "1 process, gym layer (cpu)": paired_overhead(raw, episodic_gym, pairs, "cpu"),
            "1 process, TorchRL env (cpu)": paired_overhead(raw, episodic_torchrl, pairs, "cpu"),
            "1 process, TorchRL env (wall)": paired_overhead(raw, episodic_torchrl, pairs, "wall"),
            f"{workers} workers, ParallelEnv vs AsyncVectorEnv (wall)": paired_overhead(
                raw_vector, episodic_parallel, pairs, "wall"
            ),
        }
        return rates, overheads
    finally:
        vector.close()
        parallel.close()
        parallel_step.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["box_pushing_dense", "metaworld/reach-v3"])
    parser.add_argument("--episodes", type=int, default=8, help="episodes per timed repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--pairs", type=int, default=30, help="episode pairs per overhead")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"cpu cores visible: {os.cpu_count()}; best of {args.repeats} repeats")
    for task_name in args.tasks:
        rates, overheads = bench_task(
            task_name, args.episodes, args.repeats, args.workers, args.pairs
        )
        print(f"\n== {task_name} (control steps per second, resets included)")
        for label, rate in rates.items():
            print(f"  {label:<48s} {rate:10.0f}")
        print("  overhead = episodic time / raw time, median of back-to-back episode pairs:")
        for label, ratio in overheads.items():
            print(f"    {label:<50s} {ratio:.3f}")


if __name__ == "__main__":
    main()
