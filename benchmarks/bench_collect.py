"""Env steps per second of the whole TCE training loop against raw simulation, local and on Ray.

For each task and the same number of workers ``W``:

- raw: ``W`` processes step the step-based task with random actions (resets included), the
  ceiling any collector can reach;
- local: the TCE trainer with ``env.num_workers=W`` (MultiSyncCollector), collection and
  updates included: env steps / wall time over the measured iterations;
- ray: the same with ``env.backend=ray`` and ``W`` remote collectors on a local Ray instance.

It prints steps/s and the ratios local / raw and ray / raw. The first iteration (process and
Ray start-up, first weight sync) is not measured. The machine is shared: compare ratios from
one run only.

Run: ``python benchmarks/bench_collect.py [--workers 2] [--iters 3] [--episodes 16]
[--tasks metaworld/reach-v3 box_pushing_random_init_dense]``.
"""

from __future__ import annotations

import argparse
import multiprocessing
import tempfile
import time

import numpy as np

CONFIGS = {"metaworld/reach-v3": "configs/tce_metaworld_reach.yaml",
           "box_pushing_random_init_dense": "configs/tce_box_pushing_random_init_dense.yaml"}


def _raw_worker(name: str, steps: int, seed: int) -> float:
    from torchrl_tce.envs import make_task

    task = make_task(name)
    rng = np.random.default_rng(seed)
    task.reset(seed=seed)
    start, done = time.perf_counter(), 0
    while done < steps:
        _, _, terminated, truncated, _ = task.step(rng.uniform(-1, 1, task.action_space.shape))
        done += 1
        if terminated or truncated or done % task.max_episode_steps == 0:
            task.reset()
    return time.perf_counter() - start


def raw_rate(name: str, workers: int, steps: int) -> float:
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        start = time.perf_counter()
        pool.starmap(_raw_worker, [(name, steps, seed) for seed in range(workers)])
        return workers * steps / (time.perf_counter() - start)


def loop_rate(name: str, backend: str, workers: int, iters: int, episodes: int) -> float:
    from torchrl_tce.trainers import load_config, make_trainer

    with tempfile.TemporaryDirectory() as out:
        overrides = [f"env.name={name}", f"env.backend={backend}", f"env.num_workers={workers}",
                     f"env.ray.num_collectors={workers}", f"train.episodes_per_iter={episodes}",
                     f"log.out_dir={out}", "log.logger=none", "log.progress_bar=false",
                     "eval.every_iters=0", "eval.final_episodes=0", "log.checkpoint_every_iters=1000"]
        probe = make_trainer(load_config(CONFIGS[name], overrides + ["train.total_env_steps=1"]))
        steps_per_iter = probe.steps_per_iter
        cfg = load_config(CONFIGS[name], overrides + [f"train.total_env_steps={(iters + 1) * steps_per_iter}"])
        trainer = make_trainer(cfg)
        history = trainer.train()
    measured = history[1:]
    wall = sum(row["collect_s"] + row["update_s"] for row in measured)
    return len(measured) * steps_per_iter / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iters", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--raw-steps", type=int, default=5000)
    parser.add_argument("--tasks", nargs="+", default=list(CONFIGS))
    args = parser.parse_args()
    for name in args.tasks:
        raw = raw_rate(name, args.workers, args.raw_steps)
        local = loop_rate(name, "local", args.workers, args.iters, args.episodes)
        remote = loop_rate(name, "ray", args.workers, args.iters, args.episodes)
        print(f"{name}: {args.workers} workers | raw {raw:.0f} steps/s | local loop {local:.0f} "
              f"({local / raw:.2f} x raw) | ray loop {remote:.0f} ({remote / raw:.2f} x raw)", flush=True)


if __name__ == "__main__":
    main()
