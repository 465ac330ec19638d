"""Running mean / std normalisation of network inputs (e.g. the critic's step observations)."""

from __future__ import annotations

import torch
from torch import nn


class RunningNorm(nn.Module):
    """Normalises inputs with a running mean and variance, updated explicitly by :meth:`update`.

    Statistics are merged batch-wise (parallel Welford), kept in float64 buffers (saved in the
    state dict; ``module.to(dtype)`` leaves them float64) and only change when :meth:`update` is
    called, so a forward pass inside a loss never moves them.

    Args:
        dim: feature size.
        clip: normalised values are clipped to ``[-clip, clip]``.
        eps: added to the variance.

    Example:
        >>> norm = RunningNorm(3)
        >>> norm.update(torch.randn(1000, 3) * 5 + 2)
        >>> bool(norm(torch.full((1, 3), 2.0)).abs().max() < 0.5)
        True
    """

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8) -> None:
        super().__init__()
        if int(dim) != dim or dim < 1:
            raise ValueError(f"dim must be an integer >= 1, got {dim}")
        self.clip = float(clip)
        self.eps = float(eps)
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    def _apply(self, fn, recurse=True):
        # Module.to / .double() / .half() may move the statistics but never change their dtype
        stats = {name: getattr(self, name) for name in ("mean", "var", "count")}
        super()._apply(fn, recurse)
        for name, old in stats.items():
            new = getattr(self, name)
            if new.dtype != torch.float64:
                setattr(self, name, old.to(new.device))
        return self

    @torch.no_grad()
    def update(self, values: torch.Tensor, mask: torch.Tensor | None = None) -> None:
        """Merges the statistics of ``values`` ``[*, dim]`` (rows where ``mask`` is True)."""
        flat = values.reshape(-1, values.shape[-1]).to(torch.float64)
        if mask is not None:
            flat = flat[mask.reshape(-1).to(torch.bool)]
        if flat.shape[0] == 0:
            return
        if not torch.isfinite(flat).all():
            raise ValueError("RunningNorm.update got non-finite values")
        n = float(flat.shape[0])
        batch_mean = flat.mean(0)
        batch_var = flat.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * (n / total)
        self.var.copy_((self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total)
        self.count.copy_(total)

    def forward(self, values: torch.Tensor) -> torch.Tensor:
        mean = self.mean.to(values.dtype)
        std = torch.sqrt(self.var + self.eps).to(values.dtype)
        return ((values - mean) / std).clamp(-self.clip, self.clip)
