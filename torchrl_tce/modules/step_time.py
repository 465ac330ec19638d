"""The time of each per-step state as an input feature of a step critic."""

from __future__ import annotations

import torch
from torch import nn


class AppendStepTime(nn.Module):
    """Appends the time ``j * dt`` of every state of an episode's sequence ``[*, T + 1, O]`` (``j``:
    the state's index along dim -2, state 0 at reset) as one more feature: ``[*, T + 1, O + 1]``.

    In a fixed-horizon task the return still to come depends on the time left, which the task's
    observation does not carry; the paper's step critic reads it beside the observation.

    Example:
        >>> out = AppendStepTime(dt=0.5)(torch.zeros(2, 4, 3))
        >>> out.shape, out[0, :, -1].tolist()
        (torch.Size([2, 4, 4]), [0.0, 0.5, 1.0, 1.5])
    """

    def __init__(self, dt: float) -> None:
        super().__init__()
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.dt = float(dt)

    def forward(self, states: torch.Tensor) -> torch.Tensor:
        if states.ndim < 2:
            raise ValueError(f"states must be a sequence [*, T + 1, O], got shape {tuple(states.shape)}")
        steps = torch.arange(states.shape[-2], dtype=states.dtype, device=states.device)
        times = (steps * self.dt)[:, None].expand(*states.shape[:-1], 1)
        return torch.cat([states, times], dim=-1)

    def extra_repr(self) -> str:
        return f"dt={self.dt}"
