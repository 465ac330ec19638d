"""How a trainer's policy meets its task: one env step per episode (the episodic algorithms) or
one env step per control step (the step-based ones). The :class:`~torchrl_tce.trainers.base.Trainer`
loop, evaluation and statistics go through one of these, so both families share it."""

from __future__ import annotations

import functools
import math

from tensordict import TensorDictBase
from torchrl.envs import (
    Compose,
    EnvBase,
    InitTracker,
    RewardSum,
    StepCounter,
    TransformedEnv,
    gSDENoise,
)

from torchrl_tce.envs import BatchedStepEnv, drop_reset_copies, make_env, make_step_env, make_task
from torchrl_tce.trainers.config import STEP_ALGORITHMS, RunConfig, episodic_env_kwargs
from torchrl_tce.transforms import PeriodicgSDENoise

__all__ = ["FAILURE_FLAGS", "EpisodicInteraction", "StepInteraction", "make_interaction", "make_step_training_env"]

#: the running episode return RewardSum writes at every step of a step-based env
EPISODE_RETURN_KEY = "episode_reward"
#: the episode-ending failure flags a batch's episodes are counted by (history ``train_<flag>``)
FAILURE_FLAGS = ("unstable", "invalid_action")


class EpisodicInteraction:
    """One env step is a whole episode: the action is the episode's trajectory (or its MP
    parameters), the batch is ``train.episodes_per_iter`` episodes."""

    mode = "episodic"

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        task = make_task(cfg.env.name, **dict(cfg.env.task_kwargs))
        self.horizon = int(task.max_episode_steps)
        self.dt = float(task.dt)  # of a control step
        #: the task's episode measures (e.g. hopper jump's max_height), logged beside success
        self.metric_names = tuple(getattr(task, "episode_metrics", ()))

    def env_fn(self, seed: int):
        """A picklable env factory whose env draws its first episode from ``seed``."""
        return functools.partial(make_env, self.cfg.env.name, seed=seed, **episodic_env_kwargs(self.cfg))

    def collector_env_fn(self, seed: int):
        """The env factory of one collector worker (that of :meth:`env_fn`)."""
        return self.env_fn(seed)

    @property
    def frames_per_batch(self) -> int:
        return self.cfg.train.episodes_per_iter

    @property
    def steps_per_iter(self) -> int:
        return self.cfg.train.episodes_per_iter * self.horizon

    def postproc(self):
        return drop_reset_copies()

    def batch_stats(self, batch: TensorDictBase) -> tuple[int, float, float]:
        """``(env steps, success rate, mean return)`` of a collected batch of episodes."""
        return (batch.numel() * self.horizon, float(batch["next", "success"].float().mean()),
                float(batch["next", "reward"].mean()))

    def batch_metrics(self, batch: TensorDictBase) -> dict[str, float]:
        """Mean of each task metric over the batch's episodes (NaN-aware)."""
        return {name: _nanmean(batch["next", name]) for name in self.metric_names}

    def batch_failures(self, batch: TensorDictBase) -> dict[str, int]:
        """Number of the batch's episodes that ended on each of :data:`FAILURE_FLAGS`."""
        return {flag: int(batch["next", flag].sum()) for flag in FAILURE_FLAGS}

    def episode(self, env: EnvBase, policy) -> tuple[float, float, dict[str, float]]:
        """``(success, return, task metrics)`` of one episode of ``policy`` on ``env``."""
        td = env.rollout(1, policy)
        metrics = {name: float(td["next", name].reshape(-1)[-1]) for name in self.metric_names}
        return float(td["next", "success"].float().mean()), float(td["next", "reward"].sum()), metrics


def _at_episode_ends(batch: TensorDictBase, key: str):
    """``("next", key)`` at the steps of a step-based batch that ended an episode (flat)."""
    done = batch["next", "done"].squeeze(-1)
    return batch["next", key].reshape(done.shape)[done]


def _nanmean(values) -> float:
    finite = values[~values.isnan()]
    return float(finite.mean()) if finite.numel() else math.nan


def make_step_training_env(name: str, seed: int | None = None, gsde_dims: tuple[int, int] | None = None,
                           task=None, num_envs: int = 1, gsde_resample_every: int | None = None,
                           **task_kwargs) -> TransformedEnv:
    """The step-based env of ``name`` as the step-based trainers run it: TorchRL's
    :class:`~torchrl.envs.InitTracker` (``is_init``, which resets per-episode exploration
    noise), :class:`~torchrl.envs.RewardSum` (``episode_reward``) and, with ``gsde_dims =
    (action_dim, feature_dim)``, :class:`~torchrl.envs.gSDENoise` (the gSDE noise matrix,
    redrawn at every reset; with ``gsde_resample_every`` also every that many steps, by
    :class:`~torchrl_tce.transforms.PeriodicgSDENoise` after a
    :class:`~torchrl.envs.StepCounter`). ``task``: an already made task of ``name`` (see
    :func:`~torchrl_tce.envs.make_step_env`). ``num_envs > 1``: that many copies of the task as
    one :class:`~torchrl_tce.envs.BatchedStepEnv` of batch size ``[num_envs]``."""
    transforms = [InitTracker(), RewardSum(in_keys=["reward"], out_keys=[EPISODE_RETURN_KEY])]
    if num_envs > 1:
        if task is not None:
            raise ValueError("num_envs > 1 makes its own tasks: give task only with num_envs=1")
        env = BatchedStepEnv(name, num_envs, seed=seed, **task_kwargs)
    else:
        env = make_step_env(name, seed=seed, task=task, **task_kwargs)
    if gsde_dims is not None:
        dims = dict(action_dim=gsde_dims[0], state_dim=gsde_dims[1], shape=env.batch_size)
        if gsde_resample_every is None:
            transforms.append(gSDENoise(**dims))
        else:
            transforms += [StepCounter(), PeriodicgSDENoise(every=gsde_resample_every, **dims)]
    return TransformedEnv(env, Compose(*transforms))


class StepInteraction:
    """One env step is one control step: the batch is ``step.steps_per_iter`` transitions of
    whole and partial episodes; an episode succeeds if its last step does (the success of the
    episodic tasks)."""

    mode = "step"

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        task = make_task(cfg.env.name, **dict(cfg.env.task_kwargs))
        self.horizon = int(task.max_episode_steps)
        self.dt = float(task.dt)
        self.metric_names = tuple(getattr(task, "episode_metrics", ()))
        #: gsde: (action dim, feature dim) of the noise matrix (features: the policy's last hidden layer)
        self.gsde_dims = ((int(task.action_space.shape[0]), int(cfg.policy.hidden[-1]))
                          if cfg.algorithm == "gsde" else None)

    def env_fn(self, seed: int | None, num_envs: int = 1):
        """A picklable factory of the training env (one env, e.g. for evaluation; ``num_envs >
        1``: a :class:`~torchrl_tce.envs.BatchedStepEnv` of that many copies, seeded as a
        SerialEnv's envs) whose first episode draws from ``seed``."""
        return functools.partial(make_step_training_env, self.cfg.env.name, seed=seed,
                                 gsde_dims=self.gsde_dims, num_envs=num_envs,
                                 gsde_resample_every=self.cfg.step.gsde_resample_every,
                                 **dict(self.cfg.env.task_kwargs))

    def collector_env_fn(self, seed: int):
        """The env factory of one collector worker: ``step.envs_per_worker`` copies of the task."""
        return self.env_fn(seed, self.cfg.step.envs_per_worker)

    @property
    def frames_per_batch(self) -> int:
        return self.cfg.step.steps_per_iter

    @property
    def steps_per_iter(self) -> int:
        return self.cfg.step.steps_per_iter

    def postproc(self):
        return None

    def batch_stats(self, batch: TensorDictBase) -> tuple[int, float, float]:
        """``(env steps, success rate, mean return)`` of the episodes that ended in the batch
        (NaN for both when none did)."""
        success = _at_episode_ends(batch, "is_success")
        if not success.numel():
            return batch.numel(), math.nan, math.nan
        returns = _at_episode_ends(batch, EPISODE_RETURN_KEY)
        return batch.numel(), float(success.float().mean()), float(returns.mean())

    def batch_metrics(self, batch: TensorDictBase) -> dict[str, float]:
        """Mean of each task metric at the last steps of the episodes that ended in the batch."""
        return {name: _nanmean(_at_episode_ends(batch, name)) for name in self.metric_names}

    def batch_failures(self, batch: TensorDictBase) -> dict[str, int]:
        """Number of the episodes that ended in the batch on each of :data:`FAILURE_FLAGS`."""
        return {flag: int(_at_episode_ends(batch, flag).sum()) for flag in FAILURE_FLAGS}

    def episode(self, env: EnvBase, policy) -> tuple[float, float, dict[str, float]]:
        td = env.rollout(self.horizon, policy)
        metrics = {name: float(td[-1]["next", name]) for name in self.metric_names}
        return float(td[-1]["next", "is_success"]), float(td["next", "reward"].sum()), metrics


def make_interaction(cfg: RunConfig) -> EpisodicInteraction | StepInteraction:
    """The interaction of ``cfg.algorithm``'s family."""
    if cfg.algorithm in STEP_ALGORITHMS:
        return StepInteraction(cfg)
    return EpisodicInteraction(cfg)
