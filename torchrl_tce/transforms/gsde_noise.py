"""gSDE's noise matrix redrawn every few steps of an episode, not only at its reset."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import gSDENoise

__all__ = ["PeriodicgSDENoise"]

EPS_KEY = "_eps_gSDE"  # where TorchRL's gSDEModule reads its noise matrix


class PeriodicgSDENoise(gSDENoise):
    """TorchRL's :class:`~torchrl.envs.gSDENoise`, whose noise matrix is drawn at every reset
    and, in addition, again after every ``every`` steps of an episode (step ``every``,
    ``2 every``, ... act with a fresh matrix), per env of a batch.

    It reads the steps since the reset from ``step_count_key``, so a
    :class:`~torchrl.envs.StepCounter` must come before it in the env's transforms.

    Example:
        >>> from torchrl.envs import Compose, StepCounter, TransformedEnv
        >>> from torchrl_tce.envs import make_step_env
        >>> env = TransformedEnv(make_step_env("toy/point_mass", seed=0),
        ...                      Compose(StepCounter(), PeriodicgSDENoise(action_dim=2, state_dim=8, every=4)))
        >>> eps = env.rollout(8, break_when_any_done=False)["_eps_gSDE"]
        >>> bool((eps[0] == eps[3]).all()), bool((eps[3] == eps[4]).all())
        (True, False)
    """

    def __init__(self, action_dim: int, state_dim: int, every: int, shape=None,
                 step_count_key: str = "step_count") -> None:
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"every must be a positive int, got {every!r}")
        super().__init__(state_dim=state_dim, action_dim=action_dim, shape=shape)
        self.every = every
        self.step_count_key = step_count_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict = super()._step(tensordict, next_tensordict)
        count = next_tensordict.get(self.step_count_key, None)
        if count is None:
            raise KeyError(f"PeriodicgSDENoise reads {self.step_count_key!r}: put a StepCounter before it")
        redraw = (count % self.every == 0).unsqueeze(-1)  # [*batch, 1, 1] against [*batch, action, state]
        if redraw.any():
            eps = next_tensordict.get(EPS_KEY)
            next_tensordict.set(EPS_KEY, torch.where(redraw, self.primers[EPS_KEY].rand(), eps))
        return next_tensordict
