"""Samples smooth ProDMP trajectories from a full-covariance weight Gaussian and plots them.

The plot shows, per DoF, sampled trajectories, the mean and the +-2 std band computed in closed
form from the weight Gaussian (no sampling), and the boundary condition they all start from.

Run: python -m torchrl_tce.demos.prodmp_samples --out outputs/prodmp_samples.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.prodmp import PRODMP_PRESETS


def sample_trajectories(num_samples: int = 20, seed: int = 0):
    """Box-pushing-sized ProDMP (7 DoF, 8 basis + goal): samples, mean and std of positions."""
    gen = torch.Generator().manual_seed(seed)
    mp = ProDMP(**PRODMP_PRESETS["box_pushing"], dtype=torch.float64)
    n = mp.num_params
    loc = 0.5 * torch.randn(n, generator=gen, dtype=torch.float64)
    a = torch.randn(n, n, generator=gen, dtype=torch.float64)
    scale_tril = torch.linalg.cholesky(a @ a.T / n + 0.2 * torch.eye(n, dtype=torch.float64))
    init_time = torch.zeros((), dtype=torch.float64)
    init_pos = torch.tensor([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0], dtype=torch.float64)
    init_vel = torch.zeros(7, dtype=torch.float64)
    times = mp.control_times(init_time, 100)
    weights = loc + torch.einsum("ij,sj->si", scale_tril, torch.randn(num_samples, n, generator=gen,
                                                                      dtype=torch.float64))
    pos, _ = mp.trajectory(weights, init_time, init_pos, init_vel, times)
    mean, cov = mp.marginal_mean_cov(times, loc, scale_tril, init_time, init_pos, init_vel)
    std = cov.diagonal().sqrt().view(7, -1).T
    return times, pos, mean.view(7, -1).T, std, init_pos


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("outputs/prodmp_samples.png"))
    parser.add_argument("--samples", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if args.samples < 1:
        parser.error("--samples must be >= 1")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    times, pos, mean, std, init_pos = sample_trajectories(args.samples, args.seed)
    t = torch.cat([torch.zeros(1, dtype=times.dtype), times]).numpy()
    fig, axes = plt.subplots(2, 4, figsize=(14, 6), sharex=True)
    for dof, ax in enumerate(axes.flat[:7]):
        start = init_pos[dof].expand(pos.shape[0], 1)
        for sample in torch.cat([start, pos[..., dof]], dim=-1):
            ax.plot(t, sample.numpy(), color="tab:blue", alpha=0.35, lw=0.8)
        m = torch.cat([init_pos[dof : dof + 1], mean[:, dof]]).numpy()
        s = torch.cat([torch.zeros(1, dtype=std.dtype), std[:, dof]]).numpy()
        ax.plot(t, m, color="k", lw=1.5, label="mean")
        ax.fill_between(t, m - 2 * s, m + 2 * s, color="tab:orange", alpha=0.25, label="±2 std")
        ax.set_title(f"joint {dof + 1}")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(loc="best", fontsize=8)
    axes.flat[7].axis("off")
    fig.supxlabel("time [s]")
    fig.suptitle(f"{pos.shape[0]} ProDMP trajectories from one full-covariance weight Gaussian")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    plt.close(fig)
    print(f"wrote {args.out}")
    return args.out


if __name__ == "__main__":
    main()
