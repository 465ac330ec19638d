"""Temporally correlated (1/f^beta, "pink" for beta = 1) action noise for step-based
exploration (Eberhard et al., "Pink Noise Is All You Need", ICLR 2023).

:func:`powerlaw_noise` draws Gaussian sequences whose power spectrum falls as ``1/f^beta``
(random Fourier amplitudes ``f^(-beta/2)``, Timmer & König 1995) with unit variance at every
step; :class:`PinkNoiseModule` uses one such sequence per episode and action dimension in
place of the white noise of a Gaussian (or tanh-Gaussian) policy.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType, exploration_type

__all__ = ["PinkNoiseModule", "powerlaw_noise"]


def _check_sequence(steps: int, beta: float) -> None:
    if int(steps) != steps or steps < 2:
        raise ValueError(f"steps must be an integer >= 2, got {steps}")
    if not (isinstance(beta, (int, float)) and math.isfinite(beta) and beta >= 0):
        raise ValueError(f"beta must be a finite float >= 0, got {beta}")


def powerlaw_noise(shape: tuple[int, ...] | torch.Size, steps: int, beta: float = 1.0, *,
                   generator: torch.Generator | None = None, dtype: torch.dtype = torch.float32,
                   device: torch.device | str | None = None) -> torch.Tensor:
    """Gaussian sequences ``[*shape, steps]`` with a ``1/f^beta`` power spectrum and unit
    variance at every step (in expectation over draws).

    Every rFFT bin ``k`` (frequency ``f_k = k / steps``) gets a complex Gaussian amplitude of
    scale ``f_k^(-beta/2)``; the zero frequency takes the scale of the lowest non-zero one
    (``1 / steps``), and the zero and Nyquist bins are real (their variance doubled, so every
    bin carries the same power as its complex neighbours). The inverse FFT is divided by its
    exact standard deviation. ``beta = 0`` is white noise.

    Example:
        >>> x = powerlaw_noise((2000,), 256, beta=1.0, generator=torch.Generator().manual_seed(0))
        >>> x.shape, round(float(x.var()), 1)
        (torch.Size([2000, 256]), 1.0)
    """
    _check_sequence(steps, beta)
    steps = int(steps)
    bins = steps // 2 + 1
    freqs = torch.arange(bins, dtype=torch.float64) / steps
    freqs[0] = 1.0 / steps
    amplitude = freqs.pow(-beta / 2.0)
    real_bins = [0] + ([bins - 1] if steps % 2 == 0 else [])
    # variance of the signal: (2 a_0^2 + 4 sum_k a_k^2 [+ 2 a_nyq^2]) / steps^2
    weights = torch.full((bins,), 4.0, dtype=torch.float64)
    weights[real_bins] = 2.0
    std = torch.sqrt((weights * amplitude**2).sum()) / steps
    size = (*shape, bins)
    real = torch.randn(size, generator=generator, dtype=torch.float64)
    imag = torch.randn(size, generator=generator, dtype=torch.float64)
    imag[..., real_bins] = 0.0
    real[..., real_bins] *= math.sqrt(2.0)
    spectrum = torch.complex(real * amplitude, imag * amplitude)
    noise = torch.fft.irfft(spectrum, n=steps) / std
    return noise.to(dtype=dtype, device=device)


class PinkNoiseModule(TensorDictModuleBase):
    """Replaces the white noise of a Gaussian policy's action by power-law noise, one sequence
    per episode: ``action = squash(loc + scale * eps_t)`` with ``eps_t`` the step ``t`` of a
    :func:`powerlaw_noise` sequence of the episode, drawn anew whenever ``is_init`` is set
    (TorchRL's :class:`~torchrl.envs.InitTracker` marks the first step of every episode).

    Placed after the actor (``TensorDictSequential(actor, PinkNoiseModule(...))``), it reads the
    ``loc`` and ``scale`` the actor wrote and overwrites its action while the exploration type
    is RANDOM; otherwise (deterministic evaluation) the actor's action is left as it is.
    With ``low`` / ``high`` (a tanh-Gaussian policy, :class:`~torchrl.modules.TanhNormal`),
    ``squash(u) = low + (high - low) (tanh(u) + 1) / 2``; without them the action is ``u``.

    The noise is the module's own state (per env of the batch it is called on), not part of
    its state dict: every collector worker keeps its own sequences.

    Args:
        action_dim: size of the action.
        horizon: length of the noise sequences (the task's episode length); an episode longer
            than it continues with a fresh sequence.
        beta: spectral exponent (1: pink, 0: white).
        low, high: the action bounds of a tanh-squashed policy, or None.

    Keyword Args:
        loc_key, scale_key, action_key, is_init_key: the tensordict entries.

    Example:
        >>> from tensordict import TensorDict
        >>> module = PinkNoiseModule(action_dim=2, horizon=100)
        >>> td = TensorDict({"loc": torch.zeros(3, 2), "scale": torch.ones(3, 2),
        ...                  "is_init": torch.ones(3, 1, dtype=torch.bool)}, [3])
        >>> module(td)["action"].shape
        torch.Size([3, 2])
    """

    def __init__(self, action_dim: int, horizon: int, beta: float = 1.0,
                 low: torch.Tensor | float | None = None, high: torch.Tensor | float | None = None, *,
                 loc_key: NestedKey = "loc", scale_key: NestedKey = "scale",
                 action_key: NestedKey = "action", is_init_key: NestedKey = "is_init") -> None:
        super().__init__()
        if int(action_dim) != action_dim or action_dim < 1:
            raise ValueError(f"action_dim must be an integer >= 1, got {action_dim}")
        if (low is None) != (high is None):
            raise ValueError("give both low and high (a tanh-squashed policy) or neither")
        self.action_dim = int(action_dim)
        _check_sequence(horizon, beta)  # without a draw: building it leaves torch's RNG alone
        self.horizon = int(horizon)
        self.beta = float(beta)
        self.low = None if low is None else torch.as_tensor(low, dtype=torch.float32)
        self.high = None if high is None else torch.as_tensor(high, dtype=torch.float32)
        if self.low is not None and not bool((self.high > self.low).all()):
            raise ValueError("high must be > low")
        self.loc_key, self.scale_key = loc_key, scale_key
        self.action_key, self.is_init_key = action_key, is_init_key
        self.in_keys = [loc_key, scale_key, is_init_key]
        self.out_keys = [action_key]
        self._noise: torch.Tensor | None = None  # [*batch, horizon, action_dim]
        self._step: torch.Tensor | None = None  # [*batch]

    def _draw(self, batch_shape: torch.Size, dtype: torch.dtype, device) -> torch.Tensor:
        noise = powerlaw_noise((*batch_shape, self.action_dim), self.horizon, self.beta, dtype=dtype, device=device)
        return noise.transpose(-1, -2)

    def reset(self) -> None:
        """Forgets the sequences: the next call draws new ones for every env."""
        self._noise = self._step = None

    def noise(self, is_init: torch.Tensor, dtype: torch.dtype = torch.float32, device=None) -> torch.Tensor:
        """The noise of the current step ``[*batch, action_dim]`` for a batch whose ``is_init``
        flags (``[*batch]`` or ``[*batch, 1]``) mark new episodes; advances the step."""
        batch_shape = is_init.shape[:-1] if is_init.ndim and is_init.shape[-1] == 1 else is_init.shape
        is_init = is_init.reshape(batch_shape).to(torch.bool)
        if self._noise is None or self._noise.shape[:-2] != batch_shape:
            self._noise = self._draw(batch_shape, dtype, device)
            self._step = torch.zeros(batch_shape, dtype=torch.long, device=device)
        ended = self._step >= self.horizon
        fresh = is_init | ended
        if bool(fresh.any()):
            self._noise[fresh] = self._draw(torch.Size([int(fresh.sum())]), dtype, device)
            self._step[fresh] = 0
        index = self._step[..., None, None].expand(*batch_shape, 1, self.action_dim)
        eps = self._noise.gather(-2, index).squeeze(-2)
        self._step += 1
        return eps

    def squash(self, preimage: torch.Tensor) -> torch.Tensor:
        if self.low is None:
            return preimage
        low, high = self.low.to(preimage), self.high.to(preimage)
        return low + (high - low) * (torch.tanh(preimage) + 1.0) / 2.0

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if exploration_type() not in (ExplorationType.RANDOM, None):
            return tensordict
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is None:
            raise KeyError(
                f"PinkNoiseModule needs the {self.is_init_key!r} entry to start a new noise "
                "sequence with every episode: add torchrl.envs.InitTracker() to the env"
            )
        loc, scale = tensordict.get(self.loc_key), tensordict.get(self.scale_key)
        eps = self.noise(is_init, dtype=loc.dtype, device=loc.device)
        tensordict.set(self.action_key, self.squash(loc + scale * eps))
        return tensordict
