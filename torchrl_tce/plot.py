"""Plot the ``history.csv`` of one or more runs into one figure (e.g. several seeds).

``python -m torchrl_tce.plot OUT.png RUN_DIR [RUN_DIR ...] [--labels ...] [--title ...]``
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_tce.trainers.plotting import plot_runs, read_history


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", help="output image, e.g. curves.png")
    parser.add_argument("runs", nargs="+", help="run directories (or history.csv files)")
    parser.add_argument("--labels", nargs="*", help="one label per run (default: the names)")
    parser.add_argument("--title", default="")
    args = parser.parse_args(argv)
    labels = args.labels or [Path(run).name for run in args.runs]
    if len(labels) != len(args.runs):
        parser.error(f"--labels: got {len(labels)} labels for {len(args.runs)} runs")
    plot_runs({label: read_history(run) for label, run in zip(labels, args.runs)}, args.out,
              args.title)


if __name__ == "__main__":
    main()
