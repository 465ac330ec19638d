"""Step-based critic targets and per-segment advantages for episodic (one-step) transitions."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives.value import ValueEstimatorBase
from torchrl.objectives.value.functional import generalized_advantage_estimate

ADVANTAGE_MODES = ("value_subtraction", "gae_sum")


class SegmentAdvantage(ValueEstimatorBase):
    """Critic values on the per-step states of each episode, GAE value targets, segment advantages.

    Each batch element is one episode (one env step of an episodic env) carrying its per-step
    states ``step_obs`` ``[T + 1, O]`` (``step_obs[j]`` = state after ``j`` steps), rewards
    ``[T, 1]``, done/terminated flags and a validity mask ``[T]``. The critic ``V`` is applied to
    all ``T + 1`` states; value targets for the critic are the GAE(lambda) returns (bootstrap cut
    at done; the end of the horizon counts as terminal unless ``bootstrap_truncated``).

    Index convention (consistent with :class:`~torchrl_tce.transforms.SegmentSampler`): the
    boundary action indices ``(a, b)`` of a segment are the desired states reached after steps
    ``a`` and ``b``, i.e. ``step_obs[a + 1]`` and ``step_obs[b + 1]``. The segment therefore
    covers the steps ``a + 1 .. b``:

    - ``"value_subtraction"`` (default):
      ``A = sum_{t=a+1}^{b} gamma^(t-a-1) r_t + gamma^(b-a) V(s_{b+1}) - V(s_{a+1})``, with
      ``V = 0`` for states after the episode ended;
    - ``"gae_sum"``: the sum of the step GAE advantages of steps ``a + 1 .. b``.

    Segment advantages are then normalised over all ``N * K`` entries (``normalize=True``).

    Writes ``step_value`` ``[N, T + 1, 1]``, ``("next", "step", "advantage")`` and
    ``("next", "step", "value_target")`` ``[N, T, 1]`` and ``segment_advantage`` ``[N, K]``.

    Args:
        gamma: discount (1 in every reference configuration).
        lmbda: GAE lambda of the critic targets.
        value_network: critic applied on a step-level tensordict holding the states under
            ``step_obs_key``'s last name (e.g. ``"step_obs"``), writing ``"state_value"``.
        mode: ``"value_subtraction"`` or ``"gae_sum"``.
        normalize: normalise the segment advantages.
        bootstrap_truncated: bootstrap from ``V(s_T)`` at a truncated end of the episode.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["step_obs"], out_keys=["state_value"])
        >>> est = SegmentAdvantage(gamma=1.0, lmbda=0.95, value_network=critic)
        >>> N, T = 4, 10
        >>> td = TensorDict({("next", "step_obs"): torch.randn(N, T + 1, 3),
        ...     ("next", "step", "reward"): torch.randn(N, T, 1),
        ...     ("next", "step", "done"): torch.zeros(N, T, 1, dtype=torch.bool),
        ...     ("next", "step", "terminated"): torch.zeros(N, T, 1, dtype=torch.bool),
        ...     ("next", "step", "valid"): torch.ones(N, T, dtype=torch.bool),
        ...     "segment_index": torch.tensor([[0, 4], [4, 9]]).expand(N, 2, 2)}, [N])
        >>> est(td)["segment_advantage"].shape
        torch.Size([4, 2])
    """

    @dataclass
    class _AcceptedKeys(ValueEstimatorBase._AcceptedKeys):
        """Keys read and written (see the class docstring); set with ``set_keys``."""

        step_obs: NestedKey = ("next", "step_obs")
        step_value: NestedKey = "step_value"
        reward: NestedKey = ("next", "step", "reward")
        done: NestedKey = ("next", "step", "done")
        terminated: NestedKey = ("next", "step", "terminated")
        valid: NestedKey = ("next", "step", "valid")
        advantage: NestedKey = ("next", "step", "advantage")
        value_target: NestedKey = ("next", "step", "value_target")
        value: NestedKey = "state_value"
        segment_index: NestedKey = "segment_index"
        segment_advantage: NestedKey = "segment_advantage"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        *,
        gamma: float = 1.0,
        lmbda: float = 0.95,
        value_network: TensorDictModule,
        mode: str = "value_subtraction",
        normalize: bool = True,
        bootstrap_truncated: bool = False,
        device: torch.device | None = None,
    ) -> None:
        super().__init__(value_network=value_network, device=device)
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        if not 0 <= lmbda <= 1:
            raise ValueError(f"lmbda must be in [0, 1], got {lmbda}")
        if mode not in ADVANTAGE_MODES:
            raise ValueError(f"mode must be one of {ADVANTAGE_MODES}, got {mode!r}")
        self.gamma = float(gamma)
        self.lmbda = float(lmbda)
        self.mode = mode
        self.normalize = bool(normalize)
        self.bootstrap_truncated = bool(bootstrap_truncated)

    @property
    def step_obs_key(self) -> NestedKey:
        return self.tensor_keys.step_obs

    def step_values(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Critic values ``[N, T + 1, 1]`` of all per-step states."""
        obs = tensordict.get(self.tensor_keys.step_obs)
        leaf = self.tensor_keys.step_obs
        leaf = leaf[-1] if isinstance(leaf, tuple) else leaf
        steps = TensorDict({leaf: obs}, batch_size=obs.shape[:-1])
        return self.value_network(steps).get(self.tensor_keys.value)

    def value_estimate(self, tensordict: TensorDictBase, **kwargs) -> torch.Tensor:
        """GAE value targets ``[N, T, 1]`` of the steps."""
        return self(tensordict).get(self.tensor_keys.value_target)

    def forward(self, tensordict: TensorDictBase, *, params=None, target_params=None) -> TensorDictBase:
        keys = self.tensor_keys
        reward = tensordict.get(keys.reward)
        done = tensordict.get(keys.done).to(torch.bool)
        terminated = tensordict.get(keys.terminated).to(torch.bool)
        valid = tensordict.get(keys.valid).to(torch.bool)
        if reward.ndim != 3 or reward.shape[-1] != 1:
            raise ValueError(f"{keys.reward} must have shape [N, T, 1], got {tuple(reward.shape)}")
        if not self.bootstrap_truncated:
            terminated = done  # fixed horizon: nothing follows the last step
        with torch.set_grad_enabled(self.differentiable):
            values = self.step_values(tensordict)
        if values.shape != (*reward.shape[:-2], reward.shape[-2] + 1, 1):
            raise ValueError(
                f"the critic returned {tuple(values.shape)} for step_obs of {reward.shape[-2] + 1} states"
            )
        values = values.detach() if not self.differentiable else values
        reward = torch.where(valid[..., None], reward, torch.zeros_like(reward))
        advantage, value_target = generalized_advantage_estimate(
            self.gamma, self.lmbda, values[..., :-1, :], values[..., 1:, :], reward, done, terminated
        )
        advantage = advantage * valid[..., None]
        tensordict.set(keys.step_value, values)
        tensordict.set(keys.advantage, advantage)
        tensordict.set(keys.value_target, torch.where(valid[..., None], value_target, values[..., :-1, :]))
        if keys.segment_index in tensordict.keys(include_nested=True):
            seg = self.segment_advantages(
                tensordict.get(keys.segment_index), reward[..., 0], values[..., 0],
                terminated[..., 0], advantage[..., 0],
            )
            if self.normalize:
                seg = (seg - seg.mean()) / (seg.std() + 1e-8) if seg.numel() > 1 else seg - seg.mean()
            tensordict.set(keys.segment_advantage, seg)
        return tensordict

    def segment_advantages(
        self,
        index: torch.Tensor,
        reward: torch.Tensor,
        values: torch.Tensor,
        terminated: torch.Tensor,
        step_advantage: torch.Tensor,
    ) -> torch.Tensor:
        """Unnormalised segment advantages ``[N, K]`` from boundary indices ``[N, K, 2]``.

        ``reward``, ``terminated`` (where no bootstrap follows), ``step_advantage``: ``[N, T]``;
        ``values``: ``[N, T + 1]``.
        """
        num_steps = reward.shape[-1]
        first, last = index[..., 0] + 1, index[..., 1]  # steps a+1 .. b
        if bool((index[..., 0] >= index[..., 1]).any()) or int(index.max()) >= num_steps or int(index.min()) < 0:
            raise ValueError("segment_index must hold increasing pairs of action indices in [0, T)")
        width = int((last - first).max()) + 1
        offsets = torch.arange(width, device=index.device)
        steps = first[..., None] + offsets  # [N, K, W]
        inside = steps <= last[..., None]
        steps = steps.clamp(max=num_steps - 1)
        if self.mode == "gae_sum":
            terms = torch.take_along_dim(step_advantage[:, None, :], steps, dim=-1)
            return (terms * inside).sum(-1)
        # states reached at or after a terminal step are worth nothing
        over = torch.cumsum(terminated.to(values.dtype), dim=-1) > 0
        alive = torch.cat([torch.ones_like(over[..., :1]), ~over], dim=-1)
        boot = values * alive.to(values.dtype)
        discount = self.gamma ** offsets.to(reward.dtype)
        rewards = torch.take_along_dim(reward[:, None, :], steps, dim=-1) * inside
        ret = (rewards * discount).sum(-1)
        span = (last - first + 1).to(reward.dtype)
        start_value = torch.take_along_dim(boot, first, dim=-1)
        end_value = torch.take_along_dim(boot, last + 1, dim=-1)
        return ret + self.gamma**span * end_value - start_value
