"""Aggregate a sweep's runs: ``python -m torchrl_tce.aggregate SWEEP_DIR [--out DIR]``.

Per method (config): the IQM of the final deterministic success over tasks and seeds with a
stratified bootstrap 95% interval, and one that resamples the tasks too (``aggregate.md``,
``aggregate.csv``), IQM learning curves with interval bands (``iqm_curves.png``) and
performance profiles (``performance_profiles.png``);
per task, each method's final success and training time (``per_task.md``) and its learning
curves over env steps and over training time (``curves_<task>.png``); ``smoothness.md`` when
the runs have ``analysis.json``.
"""

from __future__ import annotations

import argparse
import sys

from torchrl_tce.experiments.aggregate import aggregate_sweep


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep_dir", help="a sweep's folder (results.csv, histories.csv)")
    parser.add_argument("--out", help="output folder (default: the sweep's folder)")
    parser.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples")
    parser.add_argument("--seed", type=int, default=0, help="seed of the bootstrap")
    parser.add_argument("--partial", action="store_true",
                        help="leave methods with unfinished runs out of the statistics instead of stopping")
    args = parser.parse_args(argv)
    try:
        table = aggregate_sweep(args.sweep_dir, args.out, args.resamples, args.seed, args.partial)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(table.read_text(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
