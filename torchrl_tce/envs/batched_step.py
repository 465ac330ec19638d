"""Several step-based tasks behind one TorchRL env of batch size ``[num_envs]``."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl._utils import seed_generator
from torchrl.envs import EnvBase

from torchrl_tce.envs.make import StepInfoWrapper, make_step_env, make_task


class BatchedStepEnv(EnvBase):
    """``num_envs`` copies of a step-based task stepped in one process, as one env of batch size
    ``[num_envs]`` with the keys and specs of :func:`~torchrl_tce.envs.make_step_env`.

    A step costs one policy call and one tensordict for all copies, where ``num_envs`` separate
    envs cost one each: on Meta-World that per-step overhead is most of a step's time. Episodes
    end per copy; a collector resets only the copies that are done (TorchRL's ``"_reset"``
    mask). ``set_seed(s)`` seeds the next reset of every copy as a
    :class:`~torchrl.envs.SerialEnv` of ``num_envs`` step envs seeds its envs: copy 0 with
    ``s``, every next copy with TorchRL's ``seed_generator`` of the one before, so copy ``i``
    sees the episodes of that SerialEnv's env ``i`` (and runs seeded ``s`` and ``s + 1`` share
    no copy's episodes); ``set_seed(s, static_seed=True)`` starts every copy from the first
    episode of ``s``.

    Example:
        >>> env = BatchedStepEnv("toy/point_mass", num_envs=3, seed=0)
        >>> td = env.rollout(5)
        >>> td.batch_size, td["next", "observation"].shape[-1] == env.observation_spec["observation"].shape[-1]
        (torch.Size([3, 5]), True)
    """

    def __init__(self, name: str, num_envs: int, seed: int | None = None,
                 device: str | torch.device = "cpu", **task_kwargs: Any) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        num_envs = int(num_envs)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.name = name
        self.tasks = [StepInfoWrapper(make_task(name, **task_kwargs)) for _ in range(num_envs)]
        template = make_step_env(name, task=make_task(name, **task_kwargs))
        self.observation_spec = template.observation_spec.expand(num_envs).to(self.device)
        self.action_spec = template.action_spec.expand(num_envs, *template.action_spec.shape).to(self.device)
        self.reward_spec = template.reward_spec.expand(num_envs, *template.reward_spec.shape).to(self.device)
        self.done_spec = template.full_done_spec.expand(num_envs).to(self.device)
        template.close()
        self._obs_keys = list(self.observation_spec.keys())
        self._info_keys = [key for key in self._obs_keys if key != "observation"]
        self._dtypes = {key: self.observation_spec[key].dtype for key in self._obs_keys}
        self._pending_seeds: list[int | None] = [None] * num_envs
        self._last: list[dict[str, np.ndarray] | None] = [None] * num_envs
        if seed is not None:
            self.set_seed(seed)

    @property
    def num_envs(self) -> int:
        return len(self.tasks)

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Copy 0 draws its next episode from ``seed``, copy ``i + 1`` from
        ``seed_generator`` of copy ``i``'s seed, and the seed of a next env (``seed_generator``
        of the last copy's) is returned, as a :class:`~torchrl.envs.SerialEnv` does; with
        ``static_seed`` every copy draws from ``seed`` and ``seed`` is returned."""
        if seed is None or static_seed:
            self._pending_seeds = [None if seed is None else int(seed)] * self.num_envs
            return seed
        self._set_seed(seed)
        return seed_generator(self._pending_seeds[-1])

    def _set_seed(self, seed: int | None) -> None:
        seeds = [None if seed is None else int(seed)]
        while len(seeds) < self.num_envs:
            seeds.append(None if seed is None else seed_generator(seeds[-1]))
        self._pending_seeds = seeds

    def _entry(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, np.ndarray]:
        entry = {"observation": obs}
        for key in self._info_keys:
            entry[key] = info[key]
        return entry

    def _stack(self, entries: list[dict[str, np.ndarray]]) -> dict[str, torch.Tensor]:
        return {key: torch.as_tensor(np.stack([entry[key] for entry in entries]),
                                     dtype=self._dtypes[key], device=self.device)
                for key in self._obs_keys}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        reset = None if tensordict is None else tensordict.get("_reset", None)
        mask = (np.ones(self.num_envs, bool) if reset is None
                else reset.reshape(self.num_envs).cpu().numpy())
        for index in np.flatnonzero(mask):
            seed, self._pending_seeds[index] = self._pending_seeds[index], None
            obs, info = self.tasks[index].reset(seed=seed)
            self._last[index] = self._entry(obs, info)
        out = self._stack(self._last)
        false = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        out.update(done=false, terminated=false.clone(), truncated=false.clone())
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict.get("action").detach().cpu().numpy()
        rewards = np.empty(self.num_envs, np.float32)
        terminated = np.empty(self.num_envs, bool)
        truncated = np.empty(self.num_envs, bool)
        for index, task in enumerate(self.tasks):
            obs, rewards[index], terminated[index], truncated[index], info = task.step(actions[index])
            self._last[index] = self._entry(obs, info)
        out = self._stack(self._last)
        out["reward"] = torch.as_tensor(rewards, device=self.device).unsqueeze(-1)
        out["terminated"] = torch.as_tensor(terminated, device=self.device).unsqueeze(-1)
        out["truncated"] = torch.as_tensor(truncated, device=self.device).unsqueeze(-1)
        out["done"] = out["terminated"] | out["truncated"]
        return TensorDict(out, batch_size=self.batch_size, device=self.device)

    def close(self, *, raise_if_closed: bool = True) -> None:
        for task in self.tasks:
            task.close()
        super().close(raise_if_closed=raise_if_closed)
