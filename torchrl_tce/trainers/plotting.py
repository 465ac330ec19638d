"""Learning-curve plot of a run's history."""

from __future__ import annotations

from pathlib import Path


def plot_learning_curve(history: list[dict], path: str | Path, title: str = "") -> Path:
    """Success rate and return over env steps (training batch and deterministic evaluation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    steps = [row["env_steps"] for row in history]
    fig, (ax_s, ax_r) = plt.subplots(1, 2, figsize=(11, 4))
    ax_s.plot(steps, [row["train_success"] for row in history], label="training episodes")
    ax_r.plot(steps, [row["train_return"] for row in history], label="training episodes")
    evals = [row for row in history if row.get("eval_success") is not None]
    if evals:
        ax_s.plot([r["env_steps"] for r in evals], [r["eval_success"] for r in evals], "o-",
                  label="deterministic eval")
        ax_r.plot([r["env_steps"] for r in evals], [r["eval_return"] for r in evals], "o-",
                  label="deterministic eval")
    ax_s.set_ylim(-0.02, 1.02)
    ax_s.set_ylabel("success rate")
    ax_r.set_ylabel("episode return")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
