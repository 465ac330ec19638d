"""The learning check every algorithm's CI-sized test makes."""

from __future__ import annotations


def assert_learns(trainer, margin: float, seeds=(123, 456), episodes: int = 32) -> None:
    """Trains ``trainer`` and checks that its deterministic return on the same goals (each of
    ``seeds`` re-seeds the evaluation env) rose by more than ``margin`` on every goal set."""
    before = [trainer.evaluate(episodes=episodes, seed=seed)[1] for seed in seeds]
    trainer.train()
    after = [trainer.evaluate(episodes=episodes, seed=seed)[1] for seed in seeds]
    for b, a in zip(before, after):
        assert a > b + margin, (before, after)
