"""Aggregate statistics of a sweep (``results.csv`` and ``histories.csv`` of
:mod:`torchrl_tce.experiments.sweep`): per method (config), the IQM of the final success over
tasks and seeds with a stratified bootstrap 95% interval, IQM learning curves with interval
bands and performance profiles; per task, every method's final success and training time and
its learning curves over env steps and over training time."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import torch

from torchrl_tce.evaluation.statistics import Interval, performance_profile, stratified_bootstrap
from torchrl_tce.experiments.sweep import task_slug
from torchrl_tce.trainers.checkpoint import write_text_atomic
from torchrl_tce.trainers.machine import add_time
from torchrl_tce.trainers.machine import summary as machine_summary

__all__ = ["aggregate_sweep", "curve_scores", "final_scores", "per_task_table", "plot_task_curves", "read_rows"]

PROFILE_THRESHOLDS = torch.linspace(0.0, 1.0, 21)


def read_rows(path: str | Path) -> list[dict]:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no {path.name} at {path.parent} (run the sweep first)")
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


def _grid(rows: list[dict], method: str) -> tuple[list[str], list[str]]:
    mine = [r for r in rows if r["config"] == method]
    tasks = sorted({r["task"] for r in mine})
    seeds = sorted({r["seed"] for r in mine}, key=int)
    return tasks, seeds


def final_scores(rows: list[dict], method: str, metric: str = "success") -> tuple[torch.Tensor, list[str]]:
    """``[seeds, tasks]`` final ``metric`` of ``method``'s runs and the task names; every
    (task, seed) of the grid must have finished."""
    tasks, seeds = _grid(rows, method)
    table = {(r["task"], r["seed"]): r for r in rows if r["config"] == method}
    missing = [(t, s) for t in tasks for s in seeds if not table.get((t, s), {}).get(metric)]
    if missing:
        raise ValueError(f"{method}: no final {metric} for (task, seed) {missing[:5]}"
                         f"{' ...' if len(missing) > 5 else ''}; finish the sweep first")
    scores = torch.tensor([[float(table[(t, s)][metric]) for t in tasks] for s in seeds], dtype=torch.float64)
    return scores, tasks


def curve_scores(histories: list[dict], method: str, key: str = "eval_success") -> tuple[torch.Tensor, list[float]]:
    """``[seeds, tasks, points]`` of ``key`` at the evaluation steps every run of ``method``
    has, and those steps."""
    tasks, seeds = _grid(histories, method)
    curves: dict[tuple[str, str], dict[float, float]] = {}
    for row in histories:
        if row["config"] == method and (value := _number(row.get(key))) is not None:
            curves.setdefault((row["task"], row["seed"]), {})[float(row["env_steps"])] = value
    missing = [(t, s) for t in tasks for s in seeds if (t, s) not in curves]
    if missing:
        raise ValueError(f"{method}: no {key} history for (task, seed) {missing[:5]}")
    steps = sorted(set.intersection(*(set(c) for c in curves.values())))
    if not steps:
        raise ValueError(f"{method}: the runs share no evaluation step")
    scores = torch.tensor([[[curves[(t, s)][x] for x in steps] for t in tasks] for s in seeds],
                          dtype=torch.float64)
    return scores, steps


def _missing_runs(rows: list[dict], method: str) -> list[tuple[str, str]]:
    """The (task, seed) pairs without a final success among every task of the sweep and the
    seeds ``method`` has rows for (methods may run different numbers of seeds, not different
    tasks). ``sweep --tables`` writes a row for every planned run, so this is what is left of
    the grid; a table of finished runs only can name only the seeds a method has finished."""
    _, seeds = _grid(rows, method)
    done = {(r["task"], r["seed"]) for r in rows if r["config"] == method and _number(r.get("success")) is not None}
    return [(t, s) for t in sorted({r["task"] for r in rows}) for s in seeds if (t, s) not in done]


def _fmt(interval: Interval) -> str:
    return f"{float(interval.estimate):.3f} [{float(interval.low):.3f}, {float(interval.high):.3f}]"


def aggregate_sweep(sweep_dir: str | Path, out_dir: str | Path | None = None, num_resamples: int = 2000,
                    seed: int = 0, partial: bool = False) -> Path:
    """Writes ``aggregate.csv``, ``aggregate.md``, ``iqm_curves.png``,
    ``performance_profiles.png``, ``per_task.md``, one ``curves_<task>.png`` per task and, when
    the runs have ``analysis.json``, ``smoothness.md`` to
    ``out_dir`` (default: the sweep's folder); returns the Markdown table's path.

    A method without a final success for every task of the table and each of its seeds is an
    error, unless ``partial``: then it is left out of the interval statistics (``aggregate.md``
    names it) and kept in the per-task table and figures."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    sweep_dir = Path(sweep_dir)
    out_dir = Path(out_dir or sweep_dir)
    rows = read_rows(sweep_dir / "results.csv")
    histories = read_rows(sweep_dir / "histories.csv")
    methods = list(dict.fromkeys(r["config"] for r in rows))
    if not methods:
        raise ValueError(f"{sweep_dir / 'results.csv'} has no runs")
    gen = torch.Generator().manual_seed(seed)
    single_seed = False
    table = ["| method | runs x tasks | IQM final success [95% CI] | the same, tasks resampled too | "
             "mean final success | IQM final return [95% CI] |",
             "|---|---|---|---|---|---|"]
    csv_rows = ["method,seeds,tasks,iqm_success,ci_low,ci_high,task_ci_low,task_ci_high,mean_success,iqm_return,"
                "return_ci_low,return_ci_high"]
    fig_c = Figure(figsize=(6, 4))
    ax_c = fig_c.subplots()
    fig_p = Figure(figsize=(6, 4))
    ax_p = fig_p.subplots()
    unfinished = {}  # method -> how many of its (task, seed) pairs lack a final success
    for method in methods:
        if missing := _missing_runs(rows, method):
            if not partial:
                raise ValueError(f"{method}: no final success for (task, seed) {missing[:5]}"
                                 f"{' ...' if len(missing) > 5 else ''}; finish the sweep first (or --partial)")
            unfinished[method] = len(missing)
    for index, method in enumerate(methods):
        if method in unfinished:
            continue
        success, tasks = final_scores(rows, method, "success")
        returns, _ = final_scores(rows, method, "return")
        s_ci = stratified_bootstrap(success, num_resamples=num_resamples, generator=gen)
        t_ci = stratified_bootstrap(success, num_resamples=num_resamples, task_bootstrap=True, generator=gen)
        r_ci = stratified_bootstrap(returns, num_resamples=num_resamples, generator=gen)
        seeds = success.shape[0]
        table.append(f"| {method} | {seeds} x {len(tasks)} | {_fmt(s_ci)} | {_fmt(t_ci)} | "
                     f"{float(success.mean()):.3f} | {_fmt(r_ci)} |")
        csv_rows.append(",".join(str(v) for v in (
            method, seeds, len(tasks), float(s_ci.estimate), float(s_ci.low), float(s_ci.high), float(t_ci.low),
            float(t_ci.high), float(success.mean()), float(r_ci.estimate), float(r_ci.low), float(r_ci.high))))
        single_seed = single_seed or seeds == 1
        colour = f"C{index}"
        curves, steps = curve_scores(histories, method)
        # a single seed's stratified band has no width: its band resamples the tasks
        one_seed = curves.shape[0] == 1
        c_ci = stratified_bootstrap(curves, num_resamples=num_resamples, task_bootstrap=one_seed, generator=gen)
        ax_c.plot(steps, c_ci.estimate, "o-", ms=3, color=colour,
                  label=method + (" (1 seed: band resamples tasks)" if one_seed else ""))
        ax_c.fill_between(steps, c_ci.low, c_ci.high, color=colour, alpha=0.2)
        profile = performance_profile(success, PROFILE_THRESHOLDS, num_resamples=num_resamples, generator=gen)
        ax_p.plot(PROFILE_THRESHOLDS, profile.estimate, color=colour, label=method)
        ax_p.fill_between(PROFILE_THRESHOLDS, profile.low, profile.high, color=colour, alpha=0.2)
    ax_c.set(xlabel="env steps", ylabel="IQM deterministic success (95% CI)", ylim=(-0.02, 1.02))
    ax_c.xaxis.set_major_formatter(EngFormatter(sep=""))
    ax_p.set(xlabel="final success threshold tau", ylabel="fraction of runs with success > tau",
             ylim=(-0.02, 1.02))
    for fig, ax, name in ((fig_c, ax_c, "iqm_curves.png"), (fig_p, ax_p, "performance_profiles.png")):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # empty while no method has finished its grid
            ax.legend(fontsize="small")
        fig.tight_layout()
        out_dir.mkdir(parents=True, exist_ok=True)
        fig.savefig(out_dir / name, dpi=80)
    write_text_atomic("\n".join(csv_rows) + "\n", out_dir / "aggregate.csv")
    if unfinished:
        table += ["", "Left out of the statistics above (without a finished run for every task and seed): "
                  + ", ".join(f"{m} ({n} without a final evaluation)" for m, n in unfinished.items()) + "."]
    if single_seed:
        table += ["", "One run per task: the stratified interval has no width there; the interval with the "
                  "tasks resampled too is the uncertainty over the choice of tasks."]
    per_task = per_task_table(rows, methods)
    write_text_atomic(per_task, out_dir / "per_task.md")
    table += ["", per_task.rstrip()]
    plot_task_curves(histories, rows, methods, out_dir)
    smoothness = smoothness_table(rows, methods)
    if smoothness:
        write_text_atomic(smoothness, out_dir / "smoothness.md")
        table += ["", smoothness.rstrip()]
    return write_text_atomic("\n".join(table) + "\n", out_dir / "aggregate.md")


def smoothness_table(rows: list[dict], methods: list[str]) -> str | None:
    """A Markdown table of the smoothness metrics per method, each the mean over the method's
    finished runs of their ``analysis.json`` (``python -m torchrl_tce.analyze``); None if a
    finished run has none."""
    lines = []
    for method in methods:
        results = []
        for row in rows:
            if row["config"] != method or _number(row.get("success")) is None:
                continue
            path = Path(row["run_dir"]) / "analysis.json"
            if not path.is_file():
                return None
            results.append(json.loads(path.read_text()))
        if not results:
            continue
        keys = list(results[0]["smoothness"])
        if not lines:
            lines = ["| method | runs | " + " | ".join(keys) + " | mean lag-1 action correlation |",
                     "|---|---|" + "---|" * (len(keys) + 1)]
        means = [sum(r["smoothness"][k] for r in results) / len(results) for k in keys]
        lag1 = sum(r["action_correlation"]["mean_lag1_correlation"] for r in results) / len(results)
        lines.append(f"| {method} | {len(results)} | " + " | ".join(f"{m:.4g}" for m in means) + f" | {lag1:.3f} |")
    return "\n".join(lines) + "\n" if lines else None


def _number(value) -> float | None:
    """A CSV cell as a float; None for an empty one."""
    return float(value) if value not in (None, "", "None") else None


def _train_minutes(row: dict) -> float | None:
    seconds = _number(row.get("train_s"))
    return None if seconds is None else seconds / 60.0


def per_task_table(rows: list[dict], methods: list[str]) -> str:
    """A Markdown table of every task's final success per method (the mean over its seeds, with
    the range when there are several) and each method's mean training time per run."""
    tasks = sorted({r["task"] for r in rows})
    lines = ["| task | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for task in tasks:
        cells = []
        for method in methods:
            values = [v for r in rows if r["config"] == method and r["task"] == task
                      and (v := _number(r.get("success"))) is not None]
            if not values:
                cells.append("-")
            elif len(values) == 1:
                cells.append(f"{values[0]:.2f}")
            else:
                cells.append(f"{sum(values) / len(values):.2f} [{min(values):.2f}, {max(values):.2f}] "
                             f"({len(values)} seeds)")
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    times = []
    for method in methods:
        minutes = [m for r in rows if r["config"] == method and (m := _train_minutes(r)) is not None]
        times.append(f"{sum(minutes) / len(minutes):.1f}" if minutes else "-")
    lines.append("| training time per run (min, mean) | " + " | ".join(times) + " |")
    machines = [_machine_shares(rows, method) for method in methods]
    if any(machines):  # runs from before machines were recorded have none
        lines.append("| trained on (share of that time) | " + " | ".join(m or "-" for m in machines) + " |")
    return "\n".join(lines) + "\n"


def _machine_shares(rows: list[dict], method: str) -> str:
    """The machines a method's finished runs trained on (their ``final_eval.json``), each with
    its share of the method's training time: wall times compare only on one machine."""
    seconds: list[dict] = []
    for row in rows:
        path = Path(row["run_dir"]) / "final_eval.json"
        if row["config"] == method and _number(row.get("success")) is not None and path.is_file():
            for entry in json.loads(path.read_text()).get("machines", []):
                add_time(seconds, entry["machine"], entry["train_seconds"])
    return machine_summary(seconds)


def _runs_of(histories: list[dict], method: str, task: str) -> dict[str, list[dict]]:
    runs: dict[str, list[dict]] = {}
    for row in histories:
        if row["config"] == method and row["task"] == task:
            runs.setdefault(row["seed"], []).append(row)
    return runs


def plot_task_curves(histories: list[dict], rows: list[dict], methods: list[str], out_dir: str | Path,
                     key: str = "eval_success") -> list[Path]:
    """One figure per task, ``curves_<task>.png``: each method's ``key`` over env steps (the
    mean over seeds, a band from the lowest to the highest seed) and over training time (each
    seed's curve; the time of an iteration is its collection plus its update). The legend gives
    each method's mean training time per run on the task."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import EngFormatter

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for task in sorted({r["task"] for r in histories}):
        fig = Figure(figsize=(10, 4))
        ax_steps, ax_time = fig.subplots(1, 2, sharey=True)
        for index, method in enumerate(methods):
            runs = _runs_of(histories, method, task)
            curves = {seed: {float(r["env_steps"]): v for r in entries if (v := _number(r.get(key))) is not None}
                      for seed, entries in runs.items()}
            curves = {seed: curve for seed, curve in curves.items() if curve}
            if not curves:
                continue
            minutes = [m for r in rows if r["config"] == method and r["task"] == task
                       and (m := _train_minutes(r)) is not None]
            label = method + (f" ({sum(minutes) / len(minutes):.0f} min/run)" if minutes else "")
            colour = f"C{index}"
            steps = sorted(set.intersection(*(set(c) for c in curves.values())))
            values = torch.tensor([[c[x] for x in steps] for c in curves.values()], dtype=torch.float64)
            ax_steps.plot(steps, values.mean(0), "o-", ms=3, color=colour, label=label)
            if len(curves) > 1:
                ax_steps.fill_between(steps, values.min(0).values, values.max(0).values, color=colour, alpha=0.2)
            for n, entries in enumerate(runs[seed] for seed in sorted(runs, key=int)):
                spent, times, points = 0.0, [], []
                for r in sorted(entries, key=lambda r: float(r["env_steps"])):
                    spent += (_number(r.get("collect_s")) or 0.0) + (_number(r.get("update_s")) or 0.0)
                    if (v := _number(r.get(key))) is not None:
                        times.append(spent / 3600.0)
                        points.append(v)
                ax_time.plot(times, points, "o-", ms=2, lw=1, color=colour, label=label if n == 0 else None)
        ax_steps.set(xlabel="env steps", ylabel=f"deterministic {key.removeprefix('eval_')}", title=task)
        ax_steps.xaxis.set_major_formatter(EngFormatter(sep=""))
        ax_time.set(xlabel="training time (h, collection + update)", title=f"{task}, every seed")
        if key == "eval_success":
            ax_steps.set_ylim(-0.02, 1.02)
        for ax in (ax_steps, ax_time):
            ax.grid(alpha=0.3)
        ax_steps.legend(fontsize="small")
        fig.tight_layout()
        path = out_dir / f"curves_{task_slug(task)}.png"
        fig.savefig(path, dpi=80)
        paths.append(path)
    return paths
