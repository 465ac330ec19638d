"""Step-based critic targets and per-segment advantages for episodic (one-step) transitions."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torchrl.objectives.value import ValueEstimatorBase
from torchrl.objectives.value.functional import generalized_advantage_estimate

from torchrl_tce.layout import require

ADVANTAGE_MODES = ("value_subtraction", "gae_sum")


def segment_steps(index: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """First and last step ``[*, K]`` that each segment covers, and which segments count.

    A segment ``(a, b)`` covers the steps ``a + 1 .. b``; it counts when it covers at least one
    valid step. An episode that ended before its first segment starts (a rejected trajectory, an
    early failure) would have no segment at all; its first segment then covers the steps from
    ``0`` instead, so that what happened (e.g. the failure penalty) reaches the policy.

    Args:
        index: boundary action indices ``[*, K, 2]``.
        valid: per-step validity ``[*, T]``, a prefix mask with at least one valid step.

    Example:
        >>> index = torch.tensor([[[2, 5], [5, 8]]])
        >>> segment_steps(index, torch.tensor([[True] * 4 + [False] * 6]))
        (tensor([[3, 6]]), tensor([[5, 8]]), tensor([[ True, False]]))
        >>> segment_steps(index, torch.tensor([[True] + [False] * 9]))[0]  # ended at step 0
        tensor([[0, 6]])
    """
    valid = valid.to(torch.bool)
    if bool((valid[..., 1:] & ~valid[..., :-1]).any()):
        raise ValueError("the step validity mask must be a prefix mask (no valid step after an invalid one)")
    length = valid.sum(-1)
    if bool((length == 0).any()):
        raise ValueError("every episode needs at least one valid step")
    first, last = index[..., 0] + 1, index[..., 1]
    covered = first < length[..., None]
    early = ~covered[..., 0]
    first = first.clone()
    first[..., 0] = torch.where(early, torch.zeros_like(first[..., 0]), first[..., 0])
    covered[..., 0] = True
    return first, last, covered


def masked_normalize(values: torch.Tensor, mask: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """``(values - mean) / (std + eps)`` over the entries where ``mask`` holds; zero elsewhere.

    Example:
        >>> masked_normalize(torch.tensor([1.0, 3.0, 100.0]), torch.tensor([True, True, False]))
        tensor([-0.7071,  0.7071,  0.0000])
    """
    selected = values[mask]
    centred = values - selected.mean()
    if selected.numel() > 1:
        centred = centred / (selected.std() + eps)
    return torch.where(mask, centred, torch.zeros_like(values))


class SegmentAdvantage(ValueEstimatorBase):
    """Critic values on the per-step states of each episode, GAE value targets, segment advantages.

    Each batch element is one episode (one env step of an episodic env) carrying its per-step
    states ``("next", "step_obs")`` ``[T + 1, O]`` (state ``j`` = the state after ``j`` steps),
    rewards ``[T, 1]``, done/terminated flags and a validity mask ``[T]``. The critic ``V``
    (``value_network``) is called on the tensordict's entries it names in its ``in_keys``, e.g.
    ``("next", "step_obs")``, and writes the values of all ``T + 1`` states ``[T + 1, 1]``.
    Value targets for the critic are the GAE(lambda) returns (bootstrap cut at done; the end of
    the horizon counts as terminal unless ``bootstrap_truncated``).

    Segment convention (``docs/design.md``): a segment of boundary action indices ``(a, b)``
    (from :class:`~torchrl_tce.transforms.SegmentSampler`) covers the steps ``a + 1 .. b``,
    between the states ``a + 1`` and ``b + 1``:

    - ``"value_subtraction"`` (default):
      ``A = sum_{t=a+1}^{b} gamma^(t-a-1) r_t + gamma^(b-a) V(s_{b+1}) - V(s_{a+1})``, with
      ``V = 0`` for states after the episode ended;
    - ``"gae_sum"``: the sum of the step GAE advantages of steps ``a + 1 .. b``.

    Steps before the first segment belong to no segment. A segment counts (``valid``) when it
    covers a valid step; segments after the end of an episode do not. An episode that ended
    before its first segment (a rejected trajectory, an early failure) has its first segment
    extended to start at step 0 (``A = sum_{t=0}^{b} r_t + .. - V(s_0)``), so its penalty
    reaches the policy (:func:`segment_steps`). With ``normalize`` the advantages of the valid
    segments are normalised over the batch; the others are zero.

    Writes the step values (``value`` key, default ``("next", "step_value")``),
    ``("next", "step", "advantage")`` and ``("next", "step", "value_target")`` ``[T, 1]``, and,
    when the segment container is present, ``("segments", "advantage")`` and
    ``("segments", "valid")`` ``[K]``.

    Args:
        gamma: discount (1 in every reference configuration).
        lmbda: GAE lambda of the critic targets.
        value_network: the step critic; with a single out_key that key is the default
            ``value`` key.
        mode: ``"value_subtraction"`` or ``"gae_sum"``.
        normalize: normalise the segment advantages.
        bootstrap_truncated: bootstrap from ``V(s_T)`` at a truncated end of the episode.
        device: device of the estimator's buffers.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> critic = TensorDictModule(torch.nn.Linear(3, 1), in_keys=[("next", "step_obs")],
        ...                           out_keys=[("next", "step_value")])
        >>> est = SegmentAdvantage(gamma=1.0, lmbda=0.95, value_network=critic)
        >>> N, T = 4, 10
        >>> td = TensorDict({("next", "step_obs"): torch.randn(N, T + 1, 3),
        ...     ("next", "step", "reward"): torch.randn(N, T, 1),
        ...     ("next", "step", "done"): torch.zeros(N, T, 1, dtype=torch.bool),
        ...     ("next", "step", "terminated"): torch.zeros(N, T, 1, dtype=torch.bool),
        ...     ("next", "step", "valid"): torch.ones(N, T, dtype=torch.bool),
        ...     "segments": TensorDict(index=torch.tensor([[0, 4], [4, 9]]).expand(N, 2, 2),
        ...                            batch_size=[N, 2])}, [N])
        >>> est(td)["segments", "advantage"].shape
        torch.Size([4, 2])
    """

    @dataclass
    class _AcceptedKeys(ValueEstimatorBase._AcceptedKeys):
        """Keys read and written (see the class docstring); set with ``set_keys``."""

        value: NestedKey = ("next", "step_value")
        reward: NestedKey = ("next", "step", "reward")
        done: NestedKey = ("next", "step", "done")
        terminated: NestedKey = ("next", "step", "terminated")
        valid: NestedKey = ("next", "step", "valid")
        advantage: NestedKey = ("next", "step", "advantage")
        value_target: NestedKey = ("next", "step", "value_target")
        segment_index: NestedKey = ("segments", "index")
        segment_advantage: NestedKey = ("segments", "advantage")
        segment_valid: NestedKey = ("segments", "valid")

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
        out_keys = getattr(value_network, "out_keys", None)
        if out_keys is not None and len(out_keys) == 1:
            self.dep_keys = {"value": out_keys[0]}
        self.gamma = float(gamma)
        self.lmbda = float(lmbda)
        self.mode = mode
        self.normalize = bool(normalize)
        self.bootstrap_truncated = bool(bootstrap_truncated)

    @property
    def in_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        critic_keys = list(getattr(self.value_network, "in_keys", []))
        return critic_keys + [keys.reward, keys.done, keys.terminated, keys.valid, keys.segment_index]

    @property
    def out_keys(self) -> list[NestedKey]:
        keys = self.tensor_keys
        return [keys.value, keys.advantage, keys.value_target, keys.segment_advantage, keys.segment_valid]

    def step_values(self, tensordict: TensorDictBase) -> torch.Tensor:
        """Critic values ``[*, T + 1, 1]`` of all per-step states (differentiable)."""
        network = self.value_network
        inputs = tensordict.select(*network.in_keys, strict=False)
        for key in network.in_keys:
            require(inputs, key, "the episodic env (the critic's in_keys)")
        return require(network(inputs), self.tensor_keys.value, "the critic (the estimator's value key)")

    def value_estimate(self, tensordict: TensorDictBase, **kwargs) -> torch.Tensor:
        """GAE value targets ``[*, T, 1]`` of the steps."""
        return self(tensordict).get(self.tensor_keys.value_target)

    def forward(self, tensordict: TensorDictBase, *, params=None, target_params=None) -> TensorDictBase:
        keys = self.tensor_keys
        producer = "the episodic env"
        reward = require(tensordict, keys.reward, producer)
        done = require(tensordict, keys.done, producer).to(torch.bool)
        terminated = require(tensordict, keys.terminated, producer).to(torch.bool)
        valid = require(tensordict, keys.valid, producer).to(torch.bool)
        if reward.ndim < 2 or reward.shape[-1] != 1 or valid.shape != reward.shape[:-1]:
            raise ValueError(
                f"{keys.reward} must have shape [*, T, 1] and {keys.valid} [*, T], got "
                f"{tuple(reward.shape)} and {tuple(valid.shape)}"
            )
        if not self.bootstrap_truncated:
            terminated = done  # fixed horizon: nothing follows the last step
        with torch.set_grad_enabled(self.differentiable):
            values = self.step_values(tensordict)
        expected = (*reward.shape[:-2], reward.shape[-2] + 1, 1)
        if values.shape != expected:
            raise ValueError(
                f"the critic returned {tuple(values.shape)} at {keys.value}; expected {expected} "
                f"(one value per state, T + 1 states)"
            )
        values = values if self.differentiable else values.detach()
        reward = torch.where(valid[..., None], reward, torch.zeros_like(reward))
        advantage, value_target = generalized_advantage_estimate(
            self.gamma, self.lmbda, values[..., :-1, :], values[..., 1:, :], reward, done, terminated
        )
        advantage = advantage * valid[..., None]
        tensordict.set(keys.value, values)
        tensordict.set(keys.advantage, advantage)
        tensordict.set(keys.value_target, torch.where(valid[..., None], value_target, values[..., :-1, :]))
        index = tensordict.get(keys.segment_index, None)
        if index is not None:
            seg, seg_valid = self.segment_advantages(
                index, reward[..., 0], values[..., 0], terminated[..., 0], advantage[..., 0], valid
            )
            if self.normalize:
                seg = masked_normalize(seg, seg_valid)
            tensordict.set(keys.segment_advantage, seg)
            tensordict.set(keys.segment_valid, seg_valid)
        return tensordict

    def segment_advantages(
        self,
        index: torch.Tensor,
        reward: torch.Tensor,
        values: torch.Tensor,
        terminated: torch.Tensor,
        step_advantage: torch.Tensor,
        valid: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Unnormalised segment advantages ``[*, K]`` (zero where not valid) and the validity.

        ``index``: boundary indices ``[*, K, 2]``; ``reward``, ``terminated`` (where no bootstrap
        follows), ``step_advantage``, ``valid``: ``[*, T]``; ``values``: ``[*, T + 1]``.
        """
        num_steps = reward.shape[-1]
        name = self.tensor_keys.segment_index
        if index.shape[:-2] != reward.shape[:-1] or index.shape[-1] != 2:
            raise ValueError(
                f"{name} must have shape [*, K, 2] with the batch {tuple(reward.shape[:-1])}, "
                f"got {tuple(index.shape)}"
            )
        if bool((index[..., 0] >= index[..., 1]).any()) or int(index.max()) >= num_steps or int(index.min()) < 0:
            raise ValueError(f"{name} must hold increasing pairs of action indices in [0, T={num_steps})")
        first, last, seg_valid = segment_steps(index, valid)
        width = int((last - first).max()) + 1
        offsets = torch.arange(width, device=index.device)
        steps = first[..., None] + offsets  # [*, K, W]
        inside = steps <= last[..., None]
        steps = steps.clamp(max=num_steps - 1)
        if self.mode == "gae_sum":
            terms = torch.take_along_dim(step_advantage.unsqueeze(-2), steps, dim=-1)
            seg = (terms * inside).sum(-1)
        else:
            # states reached at or after a terminal step are worth nothing
            over = torch.cumsum(terminated.to(values.dtype), dim=-1) > 0
            alive = torch.cat([torch.ones_like(over[..., :1]), ~over], dim=-1)
            boot = values * alive.to(values.dtype)
            discount = self.gamma ** offsets.to(reward.dtype)
            rewards = torch.take_along_dim(reward.unsqueeze(-2), steps, dim=-1) * inside
            span = (last - first + 1).to(reward.dtype)
            start_value = torch.take_along_dim(boot, first, dim=-1)
            end_value = torch.take_along_dim(boot, last + 1, dim=-1)
            seg = (rewards * discount).sum(-1) + self.gamma**span * end_value - start_value
        return torch.where(seg_valid, seg, torch.zeros_like(seg)), seg_valid
