"""Segment sampling for TCE: which pairs of trajectory times the update scores."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

from torchrl_tce.modules.prodmp.tensordict_module import batch_scalar

SEGMENT_MODES = ("fixed", "random")


class SegmentSampler(Transform):
    """Cuts each episode's desired trajectory into ``num_boundaries - 1`` consecutive segments.

    Index convention: action ``k`` (row ``k`` of the desired trajectory) is the desired state at
    ``t_k = init_time + (k + 1) dt``, the state reached after step ``k``. Boundaries are action
    indices ``b_0 < b_1 < ... < b_K`` in ``[0, T - 1]``; segment ``j`` is ``(b_j, b_{j+1})``.

    Modes:
        - ``"fixed"`` (the reference scheme): stride ``I = T // num_boundaries``, remainder
          ``r = T % num_boundaries``, a random offset ``f ~ U{0, .., I + r - 1}``, boundaries
          ``f, f + I, .., f + (num_boundaries - 1) I``.
        - ``"random"``: ``num_boundaries`` distinct indices drawn uniformly and sorted.

    With ``shared=True`` (default) one draw is made per call and used for the whole batch (one
    call per training iteration, as in the reference); otherwise each episode gets its own.

    Writes ``segment_index`` ``[*, K, 2]`` (int64), ``segment_times`` ``[*, K, 2]`` and
    ``segment_pos`` ``[*, K, 2, D]`` (the desired positions at the boundaries, read from
    ``pos_key``). Use it on a replay buffer (applied when sampling), on a collected batch
    (``sampler(td)``) or appended to an episodic env.

    Args:
        num_steps: number of control steps ``T`` of a trajectory.
        dt: control time step.
        num_boundaries: number of boundary points (segments + 1; 25 in the reference).
        mode: ``"fixed"`` or ``"random"``.
        shared: one draw for the whole batch.
        pos_key, init_time_key: where the desired positions and the start time are read.
        seed: seed of the sampler's own random generator.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> sampler = SegmentSampler(num_steps=100, dt=0.02, num_boundaries=25, seed=0)
        >>> td = TensorDict({("action", "pos"): torch.zeros(8, 100, 7), "init_time": torch.zeros(8)}, [8])
        >>> td = sampler(td)
        >>> td["segment_index"].shape, td["segment_pos"].shape
        (torch.Size([8, 24, 2]), torch.Size([8, 24, 2, 7]))
    """

    def __init__(
        self,
        num_steps: int,
        dt: float,
        num_boundaries: int = 25,
        mode: str = "fixed",
        shared: bool = True,
        pos_key: NestedKey = ("action", "pos"),
        init_time_key: NestedKey = "init_time",
        seed: int | None = None,
    ) -> None:
        if int(num_steps) != num_steps or num_steps < 2:
            raise ValueError(f"num_steps must be an integer >= 2, got {num_steps}")
        if int(num_boundaries) != num_boundaries or not 2 <= num_boundaries <= num_steps:
            raise ValueError(
                f"num_boundaries must be an integer in [2, num_steps={num_steps}], got {num_boundaries}"
            )
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if mode not in SEGMENT_MODES:
            raise ValueError(f"mode must be one of {SEGMENT_MODES}, got {mode!r}")
        super().__init__(in_keys=[pos_key, init_time_key],
                         out_keys=["segment_index", "segment_times", "segment_pos"])
        self.num_steps = int(num_steps)
        self.dt = float(dt)
        self.num_boundaries = int(num_boundaries)
        self.mode = mode
        self.shared = bool(shared)
        self.pos_key = pos_key
        self.init_time_key = init_time_key
        self.generator = torch.Generator()
        self.generator.manual_seed(int(seed) if seed is not None else torch.seed())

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

    def _segments(self, tensordict: TensorDictBase) -> dict[str, torch.Tensor]:
        pos = tensordict.get(self.pos_key)
        init_time = tensordict.get(self.init_time_key)
        batch = tensordict.batch_size
        if pos.shape[:-2] != batch or pos.shape[-2] != self.num_steps:
            raise ValueError(
                f"{self.pos_key} must have shape [*batch, num_steps={self.num_steps}, D], got "
                f"{tuple(pos.shape)} for batch {tuple(batch)}"
            )
        init_time = batch_scalar(init_time, batch)
        bounds = self.sample_boundaries(() if self.shared else batch).to(pos.device)
        index = torch.stack([bounds[..., :-1], bounds[..., 1:]], dim=-1).expand(*batch, -1, -1)
        times = init_time[..., None, None] + (index + 1).to(pos.dtype) * self.dt
        flat = index.reshape(*batch, -1)
        seg_pos = torch.take_along_dim(pos, flat[..., None], dim=-2)
        return {
            "segment_index": index,
            "segment_times": times,
            "segment_pos": seg_pos.unflatten(-2, (self.num_segments, 2)),
        }

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.update(self._segments(tensordict))
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.update(self._segments(tensordict))
        return next_tensordict

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_steps={self.num_steps}, dt={self.dt}, "
            f"num_boundaries={self.num_boundaries}, mode={self.mode!r}, shared={self.shared})"
        )
