"""Segment sampling for TCE: which pairs of trajectory times the update scores."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs.transforms import Transform

SEGMENT_MODES = ("fixed", "random")


class SegmentSampler(Transform):
    """Cuts each episode's desired trajectory into ``num_boundaries - 1`` consecutive segments.

    Index convention (``docs/design.md``): action ``k`` (row ``k`` of the desired trajectory) is
    the desired state at ``t_k = init_time + (k + 1) dt``, the state reached after step ``k``.
    Boundaries are action indices ``b_0 < b_1 < ... < b_K`` in ``[0, T - 1]``; segment ``j`` is
    the pair ``(b_j, b_{j+1})`` and covers the steps ``b_j + 1 .. b_{j+1}``. Steps up to ``b_0``
    belong to no segment (the original leaves out the steps before ``b_0``, its window being one
    step earlier: ``docs/design.md`` §4; see :class:`~torchrl_tce.value.SegmentAdvantage` for
    episodes that end that early).

    Modes:
        - ``"fixed"`` (the reference scheme): stride ``I = T // num_boundaries``, remainder
          ``r = T % num_boundaries``, a random offset ``f ~ U{0, .., I + r - 1}``, boundaries
          ``f, f + I, .., f + (num_boundaries - 1) I``.
        - ``"random"``: ``num_boundaries`` distinct indices drawn uniformly and sorted.

    With ``shared=True`` (default) one draw is made per call and used for every episode of the
    batch (one call per training iteration, as in the reference); otherwise each episode gets
    its own.

    Output: a sub-tensordict at ``out_key`` (default ``"segments"``) with batch shape
    ``[*batch, K]`` holding ``"index"`` ``[*batch, K, 2]`` (int64). The value estimator and the
    loss store what they derive from the segments (advantages, validity, old log-likelihoods)
    inside that container, so drawing new segments, which replaces it, never leaves values that
    belong to other segments behind.

    Where it works:
        - on a collected batch: ``sampler(batch)``;
        - as a replay-buffer transform: segments are re-drawn for every sample, so advantages
          must be computed on the sample (``TCELoss`` does it when they are missing) and are
          normalised over that sample only;
        - appended to an episodic env (``TransformedEnv(env, SegmentSampler(...))``): the
          segments are an observation drawn at every reset (``shared`` applies to a batched
          env's reset), copied into ``"next"`` at the step. Transforms are not seeded by
          ``env.set_seed``: give each worker's sampler its own ``seed``, or leave ``seed=None``
          to draw from torch's global generator (which collectors seed per worker).

    Args:
        num_steps: number of control steps ``T`` of a trajectory.
        num_boundaries: number of boundary points (segments + 1; 25 in the reference).
        mode: ``"fixed"`` or ``"random"``.
        shared: one draw for the whole batch.
        out_key: key of the segment container.
        action_key: desired positions ``[*batch, T, D]``; when present, their length is checked
            against ``num_steps``.
        seed: seed of the sampler's own random generator; ``None`` uses torch's global one.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> sampler = SegmentSampler(num_steps=100, num_boundaries=25, seed=0)
        >>> td = sampler(TensorDict({("action", "pos"): torch.zeros(8, 100, 7)}, [8]))
        >>> td["segments"].batch_size, td["segments", "index"].shape
        (torch.Size([8, 24]), torch.Size([8, 24, 2]))
    """

    def __init__(
        self,
        num_steps: int,
        num_boundaries: int = 25,
        mode: str = "fixed",
        shared: bool = True,
        out_key: NestedKey = "segments",
        action_key: NestedKey = ("action", "pos"),
        seed: int | None = None,
    ) -> None:
        if int(num_steps) != num_steps or num_steps < 2:
            raise ValueError(f"num_steps must be an integer >= 2, got {num_steps}")
        if int(num_boundaries) != num_boundaries or not 2 <= num_boundaries <= num_steps:
            raise ValueError(
                f"num_boundaries must be an integer in [2, num_steps={num_steps}], got {num_boundaries}"
            )
        if mode not in SEGMENT_MODES:
            raise ValueError(f"mode must be one of {SEGMENT_MODES}, got {mode!r}")
        super().__init__(in_keys=[], out_keys=[out_key])
        self.num_steps = int(num_steps)
        self.num_boundaries = int(num_boundaries)
        self.mode = mode
        self.shared = bool(shared)
        self.out_key = out_key
        self.action_key = action_key
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.generator = torch.Generator()
            self.generator.manual_seed(int(seed))

    @property
    def num_segments(self) -> int:
        return self.num_boundaries - 1

    def sample_boundaries(self, batch_shape: torch.Size | tuple = ()) -> torch.Tensor:
        """Boundary action indices ``[*batch_shape, num_boundaries]`` (int64, increasing)."""
        count = int(torch.Size(batch_shape).numel())
        if self.mode == "fixed":
            stride = self.num_steps // self.num_boundaries
            spare = self.num_steps % self.num_boundaries
            offset = torch.randint(0, stride + spare, (count, 1), generator=self.generator)
            bounds = offset + stride * torch.arange(self.num_boundaries)
        else:
            keys = torch.rand(count, self.num_steps, generator=self.generator)
            bounds = keys.topk(self.num_boundaries, dim=-1).indices.sort(dim=-1).values
        return bounds.reshape(*batch_shape, self.num_boundaries)

    def segments(self, batch_shape: torch.Size | tuple, device: torch.device | None = None) -> TensorDict:
        """A fresh segment container with batch shape ``[*batch_shape, K]``."""
        batch_shape = torch.Size(batch_shape)
        bounds = self.sample_boundaries(() if self.shared else batch_shape)
        index = torch.stack([bounds[..., :-1], bounds[..., 1:]], dim=-1)
        index = index.expand(*batch_shape, -1, -1).to(device)
        return TensorDict({"index": index}, batch_size=[*batch_shape, self.num_segments], device=device)

    def _check_length(self, tensordict: TensorDictBase) -> None:
        pos = tensordict.get(self.action_key, None)
        if pos is not None and pos.shape[-2] != self.num_steps:
            raise ValueError(
                f"{self.action_key} has {pos.shape[-2]} steps but the sampler was built for "
                f"num_steps={self.num_steps}"
            )

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._check_length(tensordict)
        tensordict.set(self.out_key, self.segments(tensordict.batch_size, tensordict.device))
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.out_key, self.segments(tensordict_reset.batch_size, tensordict_reset.device))
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._check_length(tensordict)
        current = tensordict.get(self.out_key, None)
        if current is None:
            current = self.segments(next_tensordict.batch_size, next_tensordict.device)
        next_tensordict.set(self.out_key, current.clone())
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch = observation_spec.shape
        index = Bounded(low=0, high=self.num_steps - 1, shape=(*batch, self.num_segments, 2),
                        dtype=torch.int64, device=observation_spec.device)
        observation_spec[self.out_key] = Composite(
            index=index, shape=(*batch, self.num_segments), device=observation_spec.device
        )
        return observation_spec

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_steps={self.num_steps}, num_boundaries={self.num_boundaries}, "
            f"mode={self.mode!r}, shared={self.shared}, out_key={self.out_key!r})"
        )
