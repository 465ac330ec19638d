"""Time of SAC's gradient steps (``SACTrainer.gradient_step``) by learner thread count.

Two parts, both at the size of ``--config`` (default ``configs/sac_metaworld.yaml``: 2x256 ReLU
actor and Q-networks, batch 256):

- ``synthetic``: gradient steps on a replay buffer of random transitions with the Meta-World
  sizes (39-dimensional observation, 4-dimensional action), nothing simulated, at each thread
  count of ``--threads``, interleaved over ``--repeats`` repeats (median ms per step);
- ``--train N``: N iterations of ``SACTrainer.train`` on ``--task`` with the config's workers,
  once per thread count (``sac.learner_threads``), with ``sac.learning_starts`` lowered to one
  iteration's transitions; prints the median ``collect_s`` / ``update_s`` of the iterations
  after the first. This shows what the collector's worker processes leave the learner.

Run: ``python benchmarks/bench_sac_update.py [--threads 1 2] [--repeats 5] [--train 12]`` on an
otherwise idle machine (the load average is printed: other processes on the cores make the
multi-threaded figures meaningless).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import torch
from tensordict import TensorDict

from torchrl_tce.trainers import SACTrainer, load_config
from torchrl_tce.trainers.base import torch_threads

OBS_DIM, ACTION_DIM = 39, 4  # Meta-World
QUIET = ["log.logger=none", "log.progress_bar=false", "eval.every_iters=0", "eval.final_episodes=0"]


def synthetic_buffer_trainer(config: str, size: int) -> SACTrainer:
    """A SAC trainer (its own env only sizes the networks) with ``size`` random transitions."""
    trainer = SACTrainer(load_config(config, QUIET))
    batch = TensorDict({
        "observation": torch.randn(size, OBS_DIM),
        "action": torch.rand(size, ACTION_DIM) * 2 - 1,
        "next": {"observation": torch.randn(size, OBS_DIM), "reward": torch.randn(size, 1),
                 "done": torch.zeros(size, 1, dtype=torch.bool),
                 "terminated": torch.zeros(size, 1, dtype=torch.bool)},
    }, [size])
    trainer.add_transitions(batch)
    return trainer


def time_steps(trainer: SACTrainer, threads: int, steps: int) -> float:
    with torch_threads(threads):
        for _ in range(5):
            trainer.gradient_step()
        start = time.perf_counter()
        for _ in range(steps):
            trainer.gradient_step()
        return (time.perf_counter() - start) / steps * 1e3


def train_figures(config: str, task: str, threads: int, iters: int) -> tuple[float, float]:
    cfg = load_config(config)
    overrides = [*QUIET, f"env.name={task}", f"sac.learner_threads={threads}",
                 f"sac.learning_starts={cfg.step.steps_per_iter}",
                 f"train.total_env_steps={(iters + 1) * cfg.step.steps_per_iter}"]
    with tempfile.TemporaryDirectory() as out:
        trainer = SACTrainer(load_config(config, [*overrides, f"log.out_dir={out}"]))
        history = trainer.train()
    steady = history[1:]  # the first iteration also pays for starting the workers
    return (statistics.median(r["collect_s"] for r in steady),
            statistics.median(r["update_s"] for r in steady))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="configs/sac_metaworld.yaml")
    parser.add_argument("--task", default="metaworld/reach-v3")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--steps", type=int, default=100, help="gradient steps per synthetic repeat")
    parser.add_argument("--train", type=int, default=0, metavar="N", help="also N iterations of SACTrainer.train")
    args = parser.parse_args()
    print(f"cores {os.cpu_count()}, load average {os.getloadavg()[0]:.2f}, torch {torch.__version__}")

    trainer = synthetic_buffer_trainer(args.config, 20_000)
    times = {threads: [] for threads in args.threads}
    for _ in range(args.repeats):
        for threads in args.threads:
            times[threads].append(time_steps(trainer, threads, args.steps))
    base = statistics.median(times[args.threads[0]])
    for threads in args.threads:
        ms = statistics.median(times[threads])
        print(f"synthetic, {threads} thread(s): {ms:.1f} ms per gradient step "
              f"({base / ms:.2f}x against {args.threads[0]})")

    if args.train:
        for threads in args.threads:
            collect_s, update_s = train_figures(args.config, args.task, threads, args.train)
            print(f"train {args.task}, sac.learner_threads={threads}: median collect {collect_s:.2f} s, "
                  f"update {update_s:.2f} s per iteration")


if __name__ == "__main__":
    main()
