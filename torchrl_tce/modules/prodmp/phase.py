"""Exponentially decaying phase of a ProDMP."""

from __future__ import annotations

import math

import torch


class ExpDecayPhase:
    """Exponential phase ``x(t) = exp(-alpha_phase * s(t))`` with scaled time ``s``.

    Scaled time is ``s(t) = max((t - delay) / tau, 0)``: the movement waits at phase 1 until
    ``delay`` and then decays with time constant ``tau / alpha_phase``.

    Args:
        tau: duration scale of the movement (> 0).
        delay: time before the movement starts (>= 0).
        alpha_phase: decay rate of the phase (> 0).

    Example:
        >>> import torch
        >>> phase = ExpDecayPhase(tau=2.0, delay=0.0, alpha_phase=3.0)
        >>> phase.phase(torch.tensor([0.0, 2.0])).tolist()  # doctest: +ELLIPSIS
        [1.0, 0.0497...]
    """

    def __init__(self, tau: float, delay: float = 0.0, alpha_phase: float = 3.0) -> None:
        for name, value in (("tau", tau), ("delay", delay), ("alpha_phase", alpha_phase)):
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
        if tau <= 0:
            raise ValueError(f"tau must be > 0, got {tau}")
        if delay < 0:
            raise ValueError(f"delay must be >= 0, got {delay}")
        if alpha_phase <= 0:
            raise ValueError(f"alpha_phase must be > 0, got {alpha_phase}")
        self.tau = float(tau)
        self.delay = float(delay)
        self.alpha_phase = float(alpha_phase)

    def scaled_time(self, times: torch.Tensor) -> torch.Tensor:
        """``s(t) = max((t - delay) / tau, 0)``."""
        return torch.clamp((times - self.delay) / self.tau, min=0.0)

    def phase(self, times: torch.Tensor) -> torch.Tensor:
        """Phase at ``times`` (1 before the delay, decaying afterwards)."""
        return torch.exp(-self.alpha_phase * self.scaled_time(times))

    def phase_of_scaled_time(self, scaled_times: torch.Tensor) -> torch.Tensor:
        """Phase as a function of (unclamped) scaled time; used to place basis centres."""
        return torch.exp(-self.alpha_phase * scaled_times)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(tau={self.tau}, delay={self.delay}, "
            f"alpha_phase={self.alpha_phase})"
        )
