"""The main-job demo: writes a real plot and its trajectories obey the boundary condition."""

from __future__ import annotations

import torch

from torchrl_tce.demos import prodmp_samples


def test_demo_writes_png(tmp_path):
    out = prodmp_samples.main(["--out", str(tmp_path / "plot.png"), "--samples", "5"])
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(data) > 20_000  # a drawn figure, not an empty canvas


def test_demo_samples_are_consistent_with_closed_form():
    times, pos, mean, std, init_pos = prodmp_samples.sample_trajectories(num_samples=4000, seed=1)
    assert pos.shape == (4000, 100, 7)
    # Monte Carlo mean and std of the samples against the closed-form marginals
    torch.testing.assert_close(pos.mean(0), mean, atol=float(4 * std.max() / 4000**0.5), rtol=0)
    torch.testing.assert_close(pos.std(0), std, rtol=0.08, atol=1e-4)
    # one control step (0.02 s) after the pinned start the samples are still at the start
    assert (pos[:, 0] - init_pos).abs().max() < 0.05
