"""Motion analysis of trained runs: executed trajectories, smoothness, action correlations."""

from __future__ import annotations

import json
import math

import pytest

from torchrl_tce.analyze import main as analyze_main
from torchrl_tce.experiments.analysis import executed_trajectories, sampled_actions
from torchrl_tce.trainers import load_config, load_run, make_trainer

RUNS = {
    "tce": ("configs/tce_point_mass.yaml", ["train.total_env_steps=1600", "eval.final_episodes=0"]),
    "ppo": ("configs/ppo_point_mass.yaml", ["train.total_env_steps=1000"]),
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    dirs = {}
    for name, (path, overrides) in RUNS.items():
        out = tmp_path_factory.mktemp(name)
        cfg = load_config(path, [*overrides, "eval.every_iters=0", f"log.out_dir={out}", "log.logger=none",
                                 "log.progress_bar=false"])
        make_trainer(cfg).train()
        dirs[name] = out
    return dirs


def test_executed_trajectories_start_at_the_reset_state(runs):
    for run_dir in runs.values():
        trainer = load_run(run_dir)
        trajectories = executed_trajectories(trainer, episodes=3, seed=5)
        assert len(trajectories) == 3
        for t in trajectories:
            assert t.shape[1] == 2 and 2 <= t.shape[0] <= 51  # the reset state and up to 50 steps
            assert float(t[0].abs().max()) == 0.0  # the point mass starts at the origin
        for samples in (1, 4, 13):  # one, and more than a step-based run's batch of copies
            actions = sampled_actions(trainer, samples=samples, seed=5)
            assert actions.shape[0] == samples and actions.shape[2] == 2


def test_episodic_samples_are_correlated_in_time_and_step_based_ones_are_not(runs, tmp_path):
    lag1 = {}
    for name, run_dir in runs.items():
        out = tmp_path / name
        assert analyze_main([str(run_dir), "--out", str(out), "--episodes", "4", "--samples", "60"]) == 0
        result = json.loads((out / "analysis.json").read_text())
        assert all(math.isfinite(v) for v in result["smoothness"].values())
        assert (out / "action_correlation.png").stat().st_size > 5_000
        lag1[name] = result["action_correlation"]["mean_lag1_correlation"]
    assert lag1["tce"] > 0.9 and abs(lag1["ppo"]) < 0.2, lag1


def test_analyze_errors(tmp_path):
    assert analyze_main([str(tmp_path)]) == 2
    with pytest.raises(SystemExit):
        analyze_main([str(tmp_path), "--samples", "1"])
