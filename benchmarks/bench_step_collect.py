"""Env steps per second of step-based collection (PPO's) with ``step.envs_per_worker`` copies of
the task per worker, against one copy per worker and against raw simulation.

For each task and ``W`` workers: raw (``W`` processes stepping the task with random actions, as
in ``bench_collect.py``), then PPO's trainer with ``envs_per_worker`` 1 and each ``--copies``
value, interleaved over ``--reps`` repetitions: collected steps / collection time over the
measured iterations (the first is not measured), and the whole loop's steps / (collection +
update) time. It prints each figure and the ratios against one copy per worker. The machine is
shared: compare ratios from one run only.

Run: ``python benchmarks/bench_step_collect.py [--workers 2] [--iters 3] [--copies 4 8]
[--reps 2] [--tasks metaworld/reach-v3 box_pushing_random_init_dense]``.
"""

from __future__ import annotations

import argparse
import tempfile

from bench_collect import raw_rate

CONFIGS = {"metaworld/reach-v3": "configs/ppo_metaworld.yaml",
           "box_pushing_random_init_dense": "configs/ppo_box_pushing_random_init_dense.yaml"}


def step_rates(name: str, workers: int, copies: int, iters: int, steps_per_iter: int) -> tuple[float, float]:
    """(collection steps/s, loop steps/s) of PPO with ``copies`` envs per worker."""
    from torchrl_tce.trainers import load_config, make_trainer

    with tempfile.TemporaryDirectory() as out:
        overrides = [f"env.name={name}", f"env.num_workers={workers}", f"step.envs_per_worker={copies}",
                     f"step.steps_per_iter={steps_per_iter}",
                     f"train.total_env_steps={(iters + 1) * steps_per_iter}", f"log.out_dir={out}",
                     "log.logger=none", "log.progress_bar=false", "eval.every_iters=0",
                     "eval.final_episodes=0", "log.checkpoint_every_iters=1000"]
        history = make_trainer(load_config(CONFIGS[name], overrides)).train()
    measured = history[1:]
    collect = sum(row["collect_s"] for row in measured)
    loop = collect + sum(row["update_s"] for row in measured)
    steps = len(measured) * steps_per_iter
    return steps / collect, steps / loop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--iters", type=int, default=3)
    parser.add_argument("--copies", type=int, nargs="+", default=[4, 8])
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--steps-per-iter", type=int, default=8000)
    parser.add_argument("--raw-steps", type=int, default=5000)
    parser.add_argument("--tasks", nargs="+", default=list(CONFIGS))
    args = parser.parse_args()
    for name in args.tasks:
        raw = raw_rate(name, args.workers, args.raw_steps)
        print(f"{name}: {args.workers} workers | raw {raw:.0f} steps/s", flush=True)
        for rep in range(args.reps):
            one_collect, one_loop = step_rates(name, args.workers, 1, args.iters, args.steps_per_iter)
            print(f"  rep {rep} | 1 copy/worker: collect {one_collect:.0f} steps/s ({one_collect / raw:.2f} x raw),"
                  f" loop {one_loop:.0f}", flush=True)
            for copies in args.copies:
                collect, loop = step_rates(name, args.workers, copies, args.iters, args.steps_per_iter)
                print(f"  rep {rep} | {copies} copies/worker: collect {collect:.0f} steps/s "
                      f"(x{collect / one_collect:.2f} of 1 copy, {collect / raw:.2f} x raw), "
                      f"loop {loop:.0f} (x{loop / one_loop:.2f})", flush=True)


if __name__ == "__main__":
    main()
