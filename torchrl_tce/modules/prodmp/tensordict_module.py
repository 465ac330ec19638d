"""TensorDict face of the ProDMP: parameters + boundary condition in, desired trajectory out."""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

from torchrl_tce.layout import batch_scalar
from torchrl_tce.modules.prodmp.primitive import ProDMP


class _ControlGridTrajectory(nn.Module):
    """Evaluates a ProDMP on the control grid ``t0 + (k + 1) dt`` (or on given times)."""

    def __init__(self, prodmp: ProDMP, num_steps: int | None) -> None:
        super().__init__()
        if num_steps is not None and (int(num_steps) != num_steps or num_steps < 1):
            raise ValueError(f"num_steps must be an integer >= 1 or None, got {num_steps}")
        self.prodmp = prodmp
        self.num_steps = num_steps

    def forward(self, params, init_time, init_pos, init_vel, times=None):
        # TorchRL stores scalars per batch element with a trailing singleton dim.
        init_time = batch_scalar(init_time, params.shape[:-1])
        if times is None:
            if self.num_steps is None:
                raise ValueError("either num_steps must be set or a times entry must be given")
            times = self.prodmp.control_times(init_time, self.num_steps)
        return self.prodmp.trajectory(params, init_time, init_pos, init_vel, times)


class ProDMPModule(TensorDictModule):
    """A :class:`~tensordict.nn.TensorDictModule` that turns ProDMP parameters into a trajectory.

    Reads ``[params, init_time, init_pos, init_vel]`` (and ``times`` if ``times_key`` is set) and
    writes desired positions and velocities ``[*, T, D]``. Without ``times_key`` the trajectory is
    evaluated at the control-step times ``t_k = t0 + (k + 1) dt``, ``k = 0..num_steps-1``, so that
    action ``k`` is the desired state after step ``k``. It can follow a ``ProbabilisticActor`` that
    samples the parameters. ``init_time`` may be ``[*]`` or ``[*, 1]``.

    Args:
        prodmp: the primitive.
        num_steps: number of control steps ``T`` (required unless ``times_key`` is given).
        in_keys: keys of parameters, init_time, init_pos, init_vel.
        out_keys: keys of the desired positions and velocities.
        times_key: optional key of evaluation times ``[*, T]``.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> mp = ProDMP(num_dof=7, num_basis=8, tau=2.0, alpha=10.0, dt=0.02)
        >>> module = ProDMPModule(mp, num_steps=100)
        >>> td = TensorDict(
        ...     {"mp_params": torch.randn(4, 63), "init_time": torch.zeros(4, 1),
        ...      "init_pos": torch.zeros(4, 7), "init_vel": torch.zeros(4, 7)}, batch_size=[4])
        >>> module(td)["pos"].shape
        torch.Size([4, 100, 7])
    """

    def __init__(
        self,
        prodmp: ProDMP,
        num_steps: int | None = None,
        in_keys: Sequence[NestedKey] = ("mp_params", "init_time", "init_pos", "init_vel"),
        out_keys: Sequence[NestedKey] = ("pos", "vel"),
        times_key: NestedKey | None = None,
    ) -> None:
        in_keys = list(in_keys)
        out_keys = list(out_keys)
        if len(in_keys) != 4:
            raise ValueError(
                f"in_keys must name [params, init_time, init_pos, init_vel], got {in_keys}"
            )
        if len(out_keys) != 2:
            raise ValueError(f"out_keys must name [pos, vel], got {out_keys}")
        if times_key is not None:
            in_keys.append(times_key)
        super().__init__(_ControlGridTrajectory(prodmp, num_steps), in_keys=in_keys, out_keys=out_keys)

    @property
    def prodmp(self) -> ProDMP:
        return self.module.prodmp


