"""Smoothness metrics on analytic motions; IQM, stratified bootstrap intervals and performance
profiles against brute-force computations."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from scipy.stats import trim_mean
from torchrl.collectors import bootstrap_estimate

from torchrl_tce.evaluation import (
    dimensionless_jerk,
    iqm,
    jerk,
    log_dimensionless_jerk,
    max_jerk,
    mean_squared_jerk,
    performance_profile,
    smoothness_metrics,
    stratified_bootstrap,
)

# ---------------------------------------------------------------- smoothness


def times(duration: float, steps: int) -> tuple[torch.Tensor, float]:
    dt = duration / (steps - 1)
    return torch.arange(steps, dtype=torch.float64) * dt, dt


def test_cubic_motion_has_its_constant_jerk_exactly():
    t, dt = times(2.0, 41)
    a = torch.tensor([0.5, -2.0, 1.5], dtype=torch.float64)
    x = a * t[:, None] ** 3 + 0.3 * t[:, None] ** 2 - t[:, None] + 4.0
    torch.testing.assert_close(jerk(x, dt), (6 * a).expand(38, 3))
    assert float(mean_squared_jerk(x, dt)) == pytest.approx(36 * float(a.pow(2).sum()))
    assert float(max_jerk(x, dt)) == pytest.approx(6 * float(a.norm()))


def test_quartic_and_sine_match_their_integrals():
    duration, steps = 1.5, 3001
    t, dt = times(duration, steps)
    b = 0.7
    quartic = (b * t**4)[:, None]  # jerk 24 b t: mean square 192 b^2 T^2
    assert float(mean_squared_jerk(quartic, dt)) == pytest.approx(192 * b**2 * duration**2, rel=5e-3)
    assert float(max_jerk(quartic, dt)) == pytest.approx(24 * b * duration, rel=5e-3)
    omega = 2 * math.pi * 2.0  # three full periods in 1.5 s
    sine = torch.sin(omega * t)[:, None]  # jerk -omega^3 cos: mean square omega^6 / 2
    assert float(mean_squared_jerk(sine, dt)) == pytest.approx(omega**6 / 2, rel=5e-3)
    assert float(max_jerk(sine, dt)) == pytest.approx(omega**3, rel=5e-3)


@pytest.mark.parametrize("amplitude, duration", [(1.0, 1.0), (0.05, 3.0), (2.0, 0.5)])
def test_dimensionless_jerk_of_a_minimum_jerk_motion(amplitude, duration):
    t, dt = times(duration, 4001)
    tau = t / duration
    x = amplitude * (10 * tau**3 - 15 * tau**4 + 6 * tau**5)
    direction = torch.tensor([0.6, 0.8], dtype=torch.float64)  # a straight line in 2-D
    positions = x[:, None] * direction
    assert float(dimensionless_jerk(positions, dt)) == pytest.approx(720 / 1.875**2, rel=5e-3)
    assert float(log_dimensionless_jerk(positions, dt)) == pytest.approx(-math.log(720 / 1.875**2), abs=5e-3)


def test_smoother_motions_score_better_and_batches_work():
    t, dt = times(1.0, 201)
    smooth = torch.sin(math.pi * t)[:, None]
    rough = smooth + 0.01 * torch.sin(40 * math.pi * t)[:, None]
    batch = torch.stack([smooth, rough])  # [2, T, 1]
    msj = mean_squared_jerk(batch, dt)
    assert msj.shape == (2,) and msj[1] > 10 * msj[0]
    ldlj = log_dimensionless_jerk(batch, dt)
    assert ldlj[0] > ldlj[1]
    table = smoothness_metrics(batch, dt)
    assert table["mean_squared_jerk"] == pytest.approx(float(msj.mean()))


def test_smoothness_input_errors():
    with pytest.raises(ValueError, match="time steps"):
        jerk(torch.zeros(3, 2), 0.1)
    with pytest.raises(ValueError, match="dt"):
        jerk(torch.zeros(10, 2), 0.0)
    with pytest.raises(ValueError, match="finite"):
        jerk(torch.full((10, 2), float("nan")), 0.1)
    with pytest.raises(ValueError, match="T, D"):
        jerk(torch.zeros(10), 0.1)


# ---------------------------------------------------------------- statistics


@pytest.mark.parametrize("runs, tasks", [(1, 5), (3, 2), (2, 7), (5, 3), (4, 4)])
def test_iqm_is_scipys_trimmed_mean(runs, tasks):
    scores = torch.rand(runs, tasks, generator=torch.Generator().manual_seed(runs * 10 + tasks))
    assert float(iqm(scores)) == pytest.approx(float(trim_mean(scores.reshape(-1).numpy(), 0.25)))
    curves = torch.rand(runs, tasks, 6, dtype=torch.float64)
    per_point = iqm(curves)
    assert per_point.shape == (6,)
    assert float(per_point[4]) == pytest.approx(float(trim_mean(curves[..., 4].reshape(-1).numpy(), 0.25)))


def test_stratified_bootstrap_matches_the_exact_bootstrap_distribution():
    scores = torch.tensor([[0.10, 0.55], [0.40, 0.95], [0.70, 0.20]], dtype=torch.float64)
    runs, tasks = scores.shape
    per_task = [list(itertools.product(range(runs), repeat=runs)) for _ in range(tasks)]
    exact = []
    for choice in itertools.product(*per_task):  # 27 x 27 equally likely resamples
        sample = torch.stack([scores[list(rows), task] for task, rows in enumerate(choice)], dim=1)
        exact.append(float(iqm(sample)))
    exact = torch.tensor(exact, dtype=torch.float64)
    result = stratified_bootstrap(scores, num_resamples=20000, generator=torch.Generator().manual_seed(0))
    assert float(result.estimate) == pytest.approx(float(iqm(scores)))
    low, high = exact.quantile(torch.tensor([0.025, 0.975], dtype=torch.float64))
    assert float(result.low) == pytest.approx(float(low), abs=0.02)
    assert float(result.high) == pytest.approx(float(high), abs=0.02)


def test_task_bootstrap_matches_the_exact_bootstrap_over_tasks_and_runs():
    scores = torch.tensor([[0.10, 0.55, 0.30], [0.40, 0.95, 0.85]], dtype=torch.float64)
    runs, tasks = scores.shape
    exact = []
    for task_choice in itertools.product(range(tasks), repeat=tasks):  # 27 task draws
        for run_choice in itertools.product(range(runs), repeat=runs * tasks):  # 64 run draws each
            rows = torch.tensor(run_choice).reshape(tasks, runs).T
            exact.append(float(iqm(scores[rows, torch.tensor(task_choice).expand(runs, tasks)])))
    exact = torch.tensor(exact, dtype=torch.float64)
    result = stratified_bootstrap(scores, num_resamples=20000, task_bootstrap=True,
                                  generator=torch.Generator().manual_seed(0))
    assert float(result.estimate) == pytest.approx(float(iqm(scores)))
    low, high = exact.quantile(torch.tensor([0.025, 0.975], dtype=torch.float64))
    assert float(result.low) == pytest.approx(float(low), abs=0.02)
    assert float(result.high) == pytest.approx(float(high), abs=0.02)
    # one run per task: the stratified interval has no width, the task bootstrap one has
    single = scores[:1]
    flat = stratified_bootstrap(single, generator=torch.Generator().manual_seed(0))
    assert float(flat.low) == float(flat.high) == pytest.approx(float(iqm(single)))
    wide = stratified_bootstrap(single, task_bootstrap=True, generator=torch.Generator().manual_seed(0))
    assert float(wide.low) < float(iqm(single)) < float(wide.high)


def test_stratification_keeps_every_task_in_every_resample():
    # every seed agrees within a task: a stratified resample always sees the same scores
    scores = torch.tensor([[0.0, 1.0, 0.5, 0.2]]).repeat(5, 1)
    result = stratified_bootstrap(scores, num_resamples=500, generator=torch.Generator().manual_seed(1))
    assert float(result.low) == float(result.high) == float(result.estimate)
    flat = bootstrap_estimate(scores.reshape(-1), statistic="iqm", generator=torch.Generator().manual_seed(1))
    assert float(flat["estimate"]) == pytest.approx(float(result.estimate))  # TorchRL's IQM agrees
    assert float(flat["ci_high"] - flat["ci_low"]) > 0.05  # pooling the tasks would not


def test_performance_profile_counts_scores_above_each_threshold():
    scores = torch.tensor([[0.1, 0.9, 0.4], [0.5, 0.6, 0.0]])
    thresholds = torch.tensor([-1.0, 0.05, 0.45, 0.55, 0.95])
    result = performance_profile(scores, thresholds, num_resamples=300, generator=torch.Generator().manual_seed(2))
    brute = [sum(float(s) > float(th) for s in scores.reshape(-1)) / 6 for th in thresholds]
    assert result.estimate.tolist() == pytest.approx(brute)
    assert bool((result.low <= result.estimate + 1e-12).all() and (result.estimate <= result.high + 1e-12).all())
    assert result.low[0] == result.high[0] == 1.0


def test_performance_profile_intervals_are_the_exact_bootstrap_percentiles():
    """The stratified bootstrap of the fractions above each threshold against its exact
    distribution (27 x 27 equally likely resamples). These fractions are multiples of 1/6 and
    the exact 2.5% and 97.5% points lie at least 0.7 percentage points (6 standard errors of
    20000 resamples) inside a step of their distribution function, so the sampled percentiles
    must equal the exact ones."""
    scores = torch.tensor([[0.10, 0.55], [0.40, 0.95], [0.70, 0.20]], dtype=torch.float64)
    thresholds = torch.tensor([0.15, 0.3, 0.5, 0.8], dtype=torch.float64)
    runs, tasks = scores.shape
    per_task = [list(itertools.product(range(runs), repeat=runs)) for _ in range(tasks)]
    exact = []
    for choice in itertools.product(*per_task):
        sample = torch.stack([scores[list(rows), task] for task, rows in enumerate(choice)], dim=1)
        exact.append([sum(float(s) > float(th) for s in sample.reshape(-1)) / 6 for th in thresholds])
    low, high = torch.tensor(exact, dtype=torch.float64).quantile(
        torch.tensor([0.025, 0.975], dtype=torch.float64), dim=0)
    assert bool((high - low >= 1 / 3).all())  # wide intervals: a wrong resampling would show
    result = performance_profile(scores, thresholds, num_resamples=20000, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(result.low, low)
    torch.testing.assert_close(result.high, high)


def test_statistics_input_errors():
    with pytest.raises(ValueError, match="runs, tasks"):
        stratified_bootstrap(torch.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        stratified_bootstrap(torch.tensor([[0.1, float("nan")]]))
    with pytest.raises(ValueError, match="confidence"):
        stratified_bootstrap(torch.zeros(2, 2), confidence=1.0)
    with pytest.raises(ValueError, match="num_resamples"):
        stratified_bootstrap(torch.zeros(2, 2), num_resamples=0)


# ---------------------------------------------------------------- movement correlation


def test_action_correlation_recovers_an_ar1_process(tmp_path):
    from torchrl_tce.evaluation.correlation import action_correlation, plot_action_correlation

    generator = torch.Generator().manual_seed(3)
    n, steps, rho = 20000, 6, 0.8
    x = torch.empty(n, steps, 2, dtype=torch.float64)
    x[:, 0] = torch.randn(n, 2, generator=generator, dtype=torch.float64)
    for t in range(1, steps):
        x[:, t] = rho * x[:, t - 1] + math.sqrt(1 - rho**2) * torch.randn(n, 2, generator=generator,
                                                                               dtype=torch.float64)
    x[..., 1] = 0.5 * x[..., 1] + 3.0  # scale and offset do not change correlations
    corr = action_correlation(x)
    lags = (torch.arange(steps)[:, None] - torch.arange(steps)[None]).abs()
    expected = torch.zeros(2 * steps, 2 * steps, dtype=torch.float64)
    expected[:steps, :steps] = rho**lags
    expected[steps:, steps:] = rho**lags
    assert float((corr - expected).abs().max()) < 4 / math.sqrt(n) * 2
    held = action_correlation(torch.zeros(5, 3, 1))  # no variance at all
    assert torch.equal(held, torch.eye(3, dtype=torch.float64))
    out = plot_action_correlation(corr, num_dof=2, path=tmp_path / "corr.png")
    assert out.stat().st_size > 5_000
    with pytest.raises(ValueError, match="DoF blocks"):
        plot_action_correlation(corr, num_dof=5, path=tmp_path / "bad.png")
    with pytest.raises(ValueError, match="N >= 2"):
        action_correlation(torch.zeros(1, 3, 2))
