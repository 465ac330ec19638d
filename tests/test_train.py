"""The TCE training loop end to end: workers, checkpoints, resume, config errors, learning."""

from __future__ import annotations

import json

import pytest
import torch

from torchrl_tce import plot
from torchrl_tce.train import main as train_main
from torchrl_tce.trainers import ConfigError, TCETrainer, load_config
from torchrl_tce.trainers.checkpoint import load_checkpoint, save_atomic
from torchrl_tce.trainers.plotting import read_history

POINT_MASS = "configs/tce_point_mass.yaml"


def config(tmp_path, *overrides):
    return load_config(POINT_MASS, [f"log.out_dir={tmp_path}", "log.progress_bar=false", *overrides])


def test_two_workers_checkpoint_and_resume(tmp_path):
    cfg = config(tmp_path, "env.num_workers=2", "train.episodes_per_iter=8",
                 "train.total_env_steps=1200", "policy.epochs=2", "critic.epochs=2",
                 "eval.every_iters=2", "eval.episodes=2", "log.checkpoint_every_iters=1",
                 "eval.final_episodes=3", "eval.final_seed=5")
    trainer = TCETrainer(cfg)
    history = trainer.train()
    assert [row["iteration"] for row in history] == [1, 2, 3]
    assert history[-1]["env_steps"] == 3 * 8 * 50
    assert (tmp_path / "learning_curve.png").stat().st_size > 10_000
    saved = load_checkpoint(tmp_path / "checkpoint.pt")
    assert saved["iteration"] == 3 and saved["env_steps"] == 1200
    rows = read_history(tmp_path)
    assert [r["iteration"] for r in rows] == [1, 2, 3]
    assert [r["env_steps"] for r in rows] == [r["env_steps"] for r in history]
    assert rows[0]["eval_success"] is None
    assert rows[1]["eval_success"] == pytest.approx(history[1]["eval_success"])
    plot.main([str(tmp_path / "seeds.png"), str(tmp_path), str(tmp_path / "history.csv"),
                   "--labels", "a", "b"])
    assert (tmp_path / "seeds.png").stat().st_size > 10_000
    with pytest.raises(SystemExit):
        plot.main([str(tmp_path / "bad.png"), str(tmp_path), "--labels", "a", "b"])
    final = json.loads((tmp_path / "final_eval.json").read_text())
    assert (final["episodes"], final["env_steps"], final["eval_seed"]) == (3, 1200, 5)
    # the same fixed contexts and the deterministic policy give the same figures again
    assert trainer.evaluate(episodes=3, seed=5) == pytest.approx((final["success"], final["return"]))
    assert trainer.evaluate(episodes=3, seed=6)[1] != pytest.approx(final["return"])
    first_weights = {k: v.clone() for k, v in trainer.policy_net.state_dict().items()}

    # a new process (trainer) continues the run with a larger budget
    resumed_cfg = ("env.num_workers=2", "train.episodes_per_iter=8", "train.total_env_steps=2000",
                   "policy.epochs=2", "critic.epochs=2", "eval.every_iters=2", "eval.episodes=2",
                   "resume=true", "eval.final_episodes=2")
    resumed = TCETrainer(config(tmp_path, *resumed_cfg))
    assert resumed.iteration == 3
    for key, value in resumed.policy_net.state_dict().items():
        torch.testing.assert_close(value, first_weights[key])
    history = resumed.train()
    assert [row["iteration"] for row in history] == [1, 2, 3, 4, 5]
    assert history[:3] == saved["history"]
    assert [r["iteration"] for r in read_history(tmp_path / "history.csv")] == [1, 2, 3, 4, 5]
    final = json.loads((tmp_path / "final_eval.json").read_text())
    assert (final["env_steps"], final["episodes"]) == (2000, 2)

    # killed after the last checkpoint but before the final evaluation (the file left is the
    # one of the shorter run): resuming the finished run only evaluates
    (tmp_path / "final_eval.json").write_text(json.dumps({"env_steps": 1200}))
    again = TCETrainer(config(tmp_path, *resumed_cfg))
    assert again.train() == history
    assert json.loads((tmp_path / "final_eval.json").read_text()) == final


def test_checkpoint_write_is_atomic(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    save_atomic({"iteration": 1}, path)

    def broken_save(obj, handle):
        handle.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        save_atomic({"iteration": 2}, path)
    monkeypatch.undo()
    assert load_checkpoint(path) == {"iteration": 1}
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left behind


@pytest.mark.parametrize("override, field", [
    ("train.episodes_per_iter=0", "train.episodes_per_iter"),
    ("policy.lr=-1", "policy.lr"),
    ("projection.eps_mean=0", "projection.eps_mean"),
    ("critic.activation=sigmoid", "critic.activation"),
    ("env.num_workers=3", "train.episodes_per_iter"),
    ("advantage.gamma=1.5", "advantage.gamma"),
    ("policy.lr=fast", "policy.lr"),
    ("log.logger=mlflow", "log.logger"),
    ("eval.final_episodes=-1", "eval.final_episodes"),
])
def test_config_errors_name_the_field(tmp_path, override, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        config(tmp_path, override)


def test_cli_reports_config_errors(tmp_path, capsys):
    assert train_main(["--config", POINT_MASS, "policy.epochs=-3"]) == 2
    assert "policy.epochs" in capsys.readouterr().err
    assert train_main(["--config", str(tmp_path / "missing.yaml")]) == 2


def test_unknown_task_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="point_mas"):
        TCETrainer(config(tmp_path, "env.name=toy/point_mas"))


@pytest.mark.slow
def test_tce_learns_point_mass(tmp_path):
    """Deterministic return on the same goals before and after a CI-sized run (24k steps)."""
    cfg = config(tmp_path, "train.total_env_steps=24000", "eval.every_iters=0", "seed=3",
                 "eval.final_episodes=0")
    trainer = TCETrainer(cfg)
    before = [trainer.evaluate(episodes=32, seed=seed)[1] for seed in (123, 456)]
    trainer.train()
    after = [trainer.evaluate(episodes=32, seed=seed)[1] for seed in (123, 456)]
    # Returns are sums of -distance over 50 steps (about -18 for the initial policy, which
    # stays near the start); the trained one must be far better on both sets of goals.
    for b, a in zip(before, after):
        assert a > b + 5.0, (before, after)
