"""Entropy control: an inequality projection of the covariance onto ``H(pi) >= beta``.

If the entropy of a (projected) Gaussian is below the bound ``beta``, its scale is multiplied by
``exp((beta - H) / n)``, which raises ``1/2 log|Sigma|`` by exactly ``beta - H``; otherwise the
scale is returned unchanged (identity gradient). ``beta`` follows a schedule over training steps.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from torch import Tensor

from torchrl_tce.projections.gaussian import gaussian_entropy

__all__ = ["EntropySchedule", "entropy_projection"]

ScheduleKind = Literal["constant", "linear", "exponential"]


class EntropySchedule:
    """Entropy lower bound ``beta(step)`` (in nats, for the whole ``n``-dimensional Gaussian).

    Args:
        kind: ``"constant"`` (``beta = target``), ``"linear"``
            (``beta = initial + min(step, total_steps) * (target - initial) / total_steps``) or
            ``"exponential"`` (``beta = target + (initial - target) * decay ** step``).
        target: the final entropy bound (nats).
        initial: the starting bound (nats); required for ``"linear"`` and ``"exponential"``.
        total_steps: length of the linear schedule (steps, > 0).
        decay: per-step factor of the exponential schedule, in ``(0, 1)``; if omitted it is chosen
            so that the gap to ``target`` shrinks to 1% after ``total_steps`` steps.

    Example:
        >>> sched = EntropySchedule("linear", target=-10.0, initial=0.0, total_steps=100)
        >>> sched(0), sched(50), sched(500)
        (0.0, -5.0, -10.0)
    """

    def __init__(
        self,
        kind: ScheduleKind,
        target: float,
        initial: float | None = None,
        total_steps: int | None = None,
        decay: float | None = None,
    ) -> None:
        if kind not in ("constant", "linear", "exponential"):
            raise ValueError(
                f"kind must be 'constant', 'linear' or 'exponential', got {kind!r}"
            )
        if not math.isfinite(target):
            raise ValueError(f"target must be finite, got {target}")
        if kind != "constant":
            if initial is None or not math.isfinite(initial):
                raise ValueError(f"initial must be a finite float for kind={kind!r}, got {initial}")
        if kind == "linear" or (kind == "exponential" and decay is None):
            if total_steps is None or total_steps <= 0:
                raise ValueError(f"total_steps must be a positive int, got {total_steps}")
        if decay is None and kind == "exponential":
            decay = 0.01 ** (1.0 / total_steps)
        if decay is not None and not 0.0 < decay < 1.0:
            raise ValueError(f"decay must lie in (0, 1), got {decay}")
        self.kind = kind
        self.target = float(target)
        self.initial = None if initial is None else float(initial)
        self.total_steps = total_steps
        self.decay = decay

    def __call__(self, step: int) -> float:
        """The bound at training step ``step`` (>= 0)."""
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        if self.kind == "constant":
            return self.target
        if self.kind == "linear":
            frac = min(step, self.total_steps) / self.total_steps
            return self.initial + frac * (self.target - self.initial)
        return self.target + (self.initial - self.target) * self.decay**step

    def __repr__(self) -> str:
        return (
            f"EntropySchedule(kind={self.kind!r}, target={self.target}, initial={self.initial}, "
            f"total_steps={self.total_steps}, decay={self.decay})"
        )


def entropy_projection(
    scale: Tensor, bound: float | Tensor, diagonal: bool = False
) -> tuple[Tensor, Tensor]:
    """Scale up ``scale`` where its Gaussian entropy is below ``bound``.

    Args:
        scale: Cholesky factors ``[*, n, n]`` or std vectors ``[*, n]`` (``diagonal=True``).
        bound: entropy lower bound in nats (scalar or broadcastable to the batch shape).
        diagonal: whether ``scale`` is a std vector.

    Returns:
        ``(projected scale, mask of projected rows)``; the projected rows have entropy ``bound``.

    Example:
        >>> L, mask = entropy_projection(torch.eye(2) * 0.1, bound=2.0)
        >>> bool(torch.isclose(gaussian_entropy(L), torch.tensor(2.0))), bool(mask)
        (True, True)
    """
    n = scale.shape[-1]
    entropy = gaussian_entropy(scale, diagonal)
    bound = torch.as_tensor(bound, dtype=scale.dtype, device=scale.device)
    mask = entropy < bound
    factor = torch.where(mask, torch.exp((bound - entropy) / n), torch.ones_like(entropy))
    factor = factor.unsqueeze(-1) if diagonal else factor[..., None, None]
    return scale * factor, mask
