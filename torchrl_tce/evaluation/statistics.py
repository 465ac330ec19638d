"""Aggregate statistics of many runs as RL papers report them (Agarwal et al., "Deep RL at the
Edge of the Statistical Precipice", 2021): the interquartile mean (IQM) over runs and tasks,
stratified bootstrap confidence intervals, and performance profiles.

Scores are arrays ``[runs, tasks]`` (e.g. final success rates: one row per seed), or
``[runs, tasks, points]`` for curves. A stratified bootstrap resamples the runs of every task
independently, with replacement, so each resample keeps every task; the interval is the
percentile interval of the statistic over the resamples. For a single task, TorchRL's
:func:`~torchrl.collectors.bootstrap_estimate` computes the same IQM and interval.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import torch

__all__ = ["Interval", "iqm", "performance_profile", "stratified_bootstrap"]


class Interval(NamedTuple):
    """A point estimate and its confidence interval (tensors of the statistic's shape)."""

    estimate: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor


def iqm(scores: torch.Tensor, dim: int | tuple[int, ...] = (0, 1)) -> torch.Tensor:
    """Interquartile mean over ``dim``: the mean of the values left after dropping the lowest
    and the highest ``floor(n / 4)`` of the ``n`` values (TorchRL's and SciPy's
    ``trim_mean(x, 0.25)`` convention).

    Example:
        >>> iqm(torch.tensor([[0.0, 1.0, 2.0, 100.0]]), dim=(0, 1))
        tensor(1.5000)
    """
    dims = (dim,) if isinstance(dim, int) else tuple(dim)
    dims = tuple(d % scores.ndim for d in dims)
    rest = [d for d in range(scores.ndim) if d not in dims]
    flat = scores.permute(*rest, *dims).reshape(*[scores.shape[d] for d in rest], -1)
    n = flat.shape[-1]
    cut = n // 4
    return flat.sort(dim=-1).values[..., cut:n - cut].mean(-1)


def _check_scores(scores: torch.Tensor) -> torch.Tensor:
    scores = torch.as_tensor(scores, dtype=torch.float64)
    if scores.ndim < 2:
        raise ValueError(f"scores must be [runs, tasks, ...], got shape {tuple(scores.shape)}")
    if scores.shape[0] < 1 or scores.shape[1] < 1:
        raise ValueError(f"scores need at least one run and one task, got shape {tuple(scores.shape)}")
    if not bool(torch.isfinite(scores).all()):
        raise ValueError("scores must be finite")
    return scores


def stratified_bootstrap(scores: torch.Tensor, statistic: Callable[[torch.Tensor], torch.Tensor] = iqm, *,
                         num_resamples: int = 2000, confidence: float = 0.95, task_bootstrap: bool = False,
                         generator: torch.Generator | None = None) -> Interval:
    """``statistic`` of ``scores`` ``[runs, tasks, ...]`` (reducing the first two dims) with a
    stratified percentile bootstrap interval.

    Each resample draws every task's runs with replacement from that task's runs. With
    ``task_bootstrap=True`` it also draws the tasks with replacement, so the interval covers
    the choice of tasks too; with one run per task that is the only source of width (the
    stratified interval of a single run has none).

    Example:
        >>> scores = torch.tensor([[0.9, 0.2], [0.7, 0.4], [0.8, 0.3]])  # 3 seeds x 2 tasks
        >>> result = stratified_bootstrap(scores, generator=torch.Generator().manual_seed(0))
        >>> round(float(result.estimate), 3), bool(result.low <= result.estimate <= result.high)
        (0.55, True)
    """
    scores = _check_scores(scores)
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if int(num_resamples) != num_resamples or num_resamples < 1:
        raise ValueError(f"num_resamples must be an integer >= 1, got {num_resamples}")
    runs, tasks = scores.shape[:2]
    # resampled run index of every (resample, run slot, task)
    index = torch.randint(runs, (num_resamples, runs, tasks), generator=generator)
    if task_bootstrap:  # resampled task of every (resample, task slot), shared by its runs
        task = torch.randint(tasks, (num_resamples, 1, tasks), generator=generator).expand(num_resamples, runs, tasks)
    else:
        task = torch.arange(tasks).expand(num_resamples, runs, tasks)
    resampled = scores[index, task]  # [resamples, runs, tasks, ...]
    values = torch.stack([statistic(sample) for sample in resampled])
    alpha = (1.0 - confidence) / 2.0
    q = torch.tensor([alpha, 1.0 - alpha], dtype=values.dtype)
    low, high = values.quantile(q, dim=0)
    return Interval(statistic(scores), low, high)


def performance_profile(scores: torch.Tensor, thresholds: torch.Tensor, **bootstrap) -> Interval:
    """Fraction of (run, task) scores above each threshold ``[thresholds]``, with stratified
    bootstrap intervals (``bootstrap``: the keyword arguments of :func:`stratified_bootstrap`).

    Example:
        >>> scores = torch.tensor([[0.1, 0.9], [0.5, 0.6]])
        >>> performance_profile(scores, torch.tensor([0.0, 0.55, 1.0])).estimate
        tensor([1.0000, 0.5000, 0.0000], dtype=torch.float64)
    """
    thresholds = torch.as_tensor(thresholds, dtype=torch.float64).reshape(-1)

    def above(sample: torch.Tensor) -> torch.Tensor:
        return (sample.reshape(-1, 1) > thresholds).to(torch.float64).mean(0)

    return stratified_bootstrap(_check_scores(scores), above, **bootstrap)
