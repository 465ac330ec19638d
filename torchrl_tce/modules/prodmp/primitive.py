"""Probabilistic dynamic movement primitive (ProDMP) in closed form, batched and differentiable."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn
from torch.distributions import MultivariateNormal

from torchrl_tce.modules.prodmp.basis import NormalizedRBFBasis, ProDMPBasis
from torchrl_tce.modules.prodmp.phase import ExpDecayPhase

#: variance floor (rad^2) of the covariance regularisation: see :meth:`ProDMP._gaussian`
DEGENERATE_VARIANCE = 1e-12
#: what the maximum of the covariance regularisation runs over: each covariance's own diagonal,
#: or every diagonal entry of the batch (all episodes, segments and DoFs of one call)
REG_SCOPES = ("each", "batch")


class LinearMap(NamedTuple):
    """Affine map from ProDMP parameters to trajectory values: ``y[..., t, d] = H[..., t, :] @ w_d + c[..., t, d]``.

    The map is block diagonal over DoFs with the same block for every DoF, so it is stored
    compactly: ``basis`` ``[*, T, G]`` (``G`` parameters per DoF, already scaled) and ``offset``
    ``[*, T, D]`` (boundary-condition part). :meth:`dense` builds the full ``[*, D*T, D*G]``
    matrix with DoF-major rows and columns.
    """

    basis: torch.Tensor
    offset: torch.Tensor

    def apply(self, params: torch.Tensor) -> torch.Tensor:
        """Trajectory values ``[*, T, D]`` for parameters ``[*, D*G]``."""
        num_dof = self.offset.shape[-1]
        weights = params.unflatten(-1, (num_dof, self.basis.shape[-1]))
        return torch.einsum("...tg,...dg->...td", self.basis, weights) + self.offset

    def dense(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Full matrix ``H`` ``[*, D*T, D*G]`` and offset ``c`` ``[*, D*T]`` (DoF-major)."""
        num_dof = self.offset.shape[-1]
        eye = torch.eye(num_dof, dtype=self.basis.dtype, device=self.basis.device)
        # [*, D, T, D, G] -> rows (d, t), columns (d', g)
        full = torch.einsum("de,...tg->...dteg", eye, self.basis)
        full = full.flatten(-2, -1).flatten(-3, -2)
        return full, self.offset.transpose(-1, -2).flatten(-2, -1)


class SegmentBasis(NamedTuple):
    """What :meth:`ProDMP.segment_distribution` needs besides the Gaussian (:meth:`ProDMP.segment_basis`).

    ``lmap``: the linear map at the ``R`` distinct boundary times (``K + 1`` for consecutive
    segments, else ``2 K``); ``pair`` ``[*, R, G, 2]``: the basis at each row and at the other
    boundary of its segment; ``block_index``: the DoF-major layout of a segment's ``[2D, 2D]``
    covariance. The basis has no batch dims when the batch shares the segment times; the
    offset always has them.
    """

    lmap: LinearMap
    pair: torch.Tensor
    contiguous: bool
    block_index: torch.Tensor

    def boundary_slices(self) -> tuple[slice, slice]:
        """Rows of the segments' start and end times."""
        if self.contiguous:
            return slice(0, -1), slice(1, None)
        return slice(0, None, 2), slice(1, None, 2)

    def select(self, index: torch.Tensor) -> SegmentBasis:
        """The basis of the episodes ``index`` of a batch with one batch dimension."""
        per_episode = self.lmap.basis.ndim > 2
        basis = self.lmap.basis[index] if per_episode else self.lmap.basis
        pair = self.pair[index] if per_episode else self.pair
        return SegmentBasis(LinearMap(basis, self.lmap.offset[index]), pair, self.contiguous,
                            self.block_index)


class ProDMP(nn.Module):
    """ProDMP: the closed-form solution of a critically damped DMP with an RBF forcing term.

    Trajectories are linear in the parameters: per DoF ``num_basis`` weights then one goal
    (DoF-major layout, ``num_params = num_dof * (num_basis + 1)``; without the goal or weights
    when those are disabled). The boundary condition ``(init_time, init_pos, init_vel)`` is met
    exactly. Positions at any times inside the precomputed range are obtained by linear
    interpolation of bases precomputed on a scaled-time grid, so everything is batched over
    arbitrary leading dimensions and differentiable with respect to parameters, boundary
    conditions and times. Conventions follow the reference implementation (see docs/design.md §5).

    Args:
        num_dof: number of degrees of freedom ``D``.
        num_basis: number of RBF weights per DoF ``B`` (>= 1).
        tau: duration scale (> 0).
        delay: start delay (>= 0).
        alpha_phase: phase decay rate.
        alpha: DMP stiffness (``beta = alpha / 4``).
        basis_bandwidth_factor: RBF bandwidth factor.
        num_basis_outside: RBF centres outside ``[delay, delay + tau]`` on each side.
        weights_scale: scale of the weight parameters.
        goal_scale: scale of the goal parameter.
        auto_scale_basis: also divide each basis by its maximum on the grid.
        relative_goal: the goal parameter is an offset from ``init_pos``.
        disable_goal: the goal parameter is fixed to zero (to ``init_pos`` with ``relative_goal``).
        disable_weights: the weights are fixed to zero.
        learn_tau: the duration scale is a parameter: the first entry of every parameter
            vector (> 0; ``tau`` above then only sets the grid resolution, use the smallest
            value expected).
        learn_delay: the delay is a parameter: the entry after the duration (or the first)
            (>= 0). With a learned duration or delay the trajectory is no longer linear in the
            parameters: :meth:`trajectory` takes them, the Gaussian marginals (TCE's segment
            likelihood) do not.
        tau_bound, delay_bound: ``(low, high)`` of a learned duration / delay. The trajectory
            is evaluated with the timing clamped into them (the original tasks' black-box
            execution clips the parameters to their bounds); :meth:`timing_violation` measures
            how far a sample lies outside. Without bounds a learned duration must be > 0 and a
            delay >= 0.
        dt: control time step (sets the grid resolution).
        precompute_length: extent of the grid in scaled time; later times are an error.
        dtype, device: of the precomputed tables; inputs must have the same dtype.
        validate_args: check shapes, dtypes, finiteness and the time range of inputs.

    Example:
        >>> import torch
        >>> mp = ProDMP(num_dof=2, num_basis=4, tau=1.0, dt=0.01, dtype=torch.float64)
        >>> params = torch.randn(3, mp.num_params, dtype=torch.float64)
        >>> t0, y0, dy0 = torch.zeros(3, dtype=torch.float64), torch.ones(3, 2, dtype=torch.float64), torch.zeros(3, 2, dtype=torch.float64)
        >>> times = mp.control_times(t0, num_steps=100)
        >>> pos, vel = mp.trajectory(params, t0, y0, dy0, times)
        >>> pos.shape
        torch.Size([3, 100, 2])
    """

    def __init__(
        self,
        num_dof: int,
        num_basis: int,
        tau: float = 1.0,
        delay: float = 0.0,
        alpha_phase: float = 3.0,
        alpha: float = 25.0,
        basis_bandwidth_factor: float = 3.0,
        num_basis_outside: int = 0,
        weights_scale: float = 1.0,
        goal_scale: float = 1.0,
        auto_scale_basis: bool = False,
        relative_goal: bool = False,
        disable_goal: bool = False,
        disable_weights: bool = False,
        learn_tau: bool = False,
        learn_delay: bool = False,
        tau_bound: tuple[float, float] | None = None,
        delay_bound: tuple[float, float] | None = None,
        dt: float = 0.01,
        precompute_length: float = 6.0,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str | None = None,
        validate_args: bool = True,
    ) -> None:
        super().__init__()
        if int(num_dof) != num_dof or num_dof < 1:
            raise ValueError(f"num_dof must be an integer >= 1, got {num_dof}")
        if disable_goal and disable_weights:
            raise ValueError("disable_goal and disable_weights cannot both be set")
        if not dtype.is_floating_point:
            raise TypeError(f"dtype must be a floating point dtype, got {dtype}")
        for name, value in (("weights_scale", weights_scale), ("goal_scale", goal_scale)):
            if not torch.isfinite(torch.tensor(float(value))):
                raise ValueError(f"{name} must be finite, got {value}")
        self.phase = ExpDecayPhase(tau=tau, delay=delay, alpha_phase=alpha_phase)
        self.rbf = NormalizedRBFBasis(self.phase, num_basis, basis_bandwidth_factor, num_basis_outside)
        grid = ProDMPBasis(self.rbf, alpha=alpha, dt=dt, length=precompute_length)
        self.num_dof = int(num_dof)
        self.num_basis = int(num_basis)
        self.tau = float(tau)
        self.dt = float(dt)
        self.relative_goal = bool(relative_goal)
        self.disable_goal = bool(disable_goal)
        self.disable_weights = bool(disable_weights)
        self.learn_tau = bool(learn_tau)
        self.learn_delay = bool(learn_delay)
        self.num_timing_params = int(self.learn_tau) + int(self.learn_delay)
        self.tau_bound = self._timing_bound("tau_bound", tau_bound, self.learn_tau, "learn_tau", 0.0, False)
        self.delay_bound = self._timing_bound("delay_bound", delay_bound, self.learn_delay, "learn_delay",
                                              0.0, True)
        self.precompute_length = float(precompute_length)
        self.validate_args = validate_args
        self._grid_step = grid.step

        scale = torch.full((num_basis + 1,), float(weights_scale), dtype=torch.float64)
        scale[-1] = float(goal_scale)
        if auto_scale_basis:
            scale = scale * grid.auto_scale_factors()
        active = list(range(num_basis + 1))
        if disable_weights:
            active = [num_basis]
        elif disable_goal:
            active = active[:-1]
        self._num_columns = num_basis + 1
        self.register_buffer("table", grid.table().to(dtype=dtype, device=device))
        self.register_buffer("active_scale", scale[active].to(dtype=dtype, device=device))
        self.register_buffer("active_columns", torch.tensor(active, device=device))

    # ------------------------------------------------------------------ sizes
    @property
    def params_per_dof(self) -> int:
        """Parameters per DoF ``G`` (``num_basis + 1`` with goal and weights)."""
        return self.active_columns.numel()

    @property
    def num_params(self) -> int:
        """Total number of parameters: the learned timing (0-2) then ``D * G``."""
        return self.num_timing_params + self.num_dof * self.params_per_dof

    def split_timing(self, params: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """``(tau, delay, shape parameters)`` of ``params`` ``[*, P]``; ``None`` for a timing that
        is not learned (the constructor's value holds)."""
        index, tau, delay = 0, None, None
        if self.learn_tau:
            tau, index = params[..., 0], 1
        if self.learn_delay:
            delay, index = params[..., index], index + 1
        return tau, delay, params[..., index:]

    @staticmethod
    def _timing_bound(name, bound, learned, flag, floor, floor_allowed):
        if bound is None:
            return None
        if not learned:
            raise ValueError(f"{name} needs {flag}=True")
        low, high = (float(b) for b in bound)
        if not (low < high and (low > floor or (floor_allowed and low == floor))):
            raise ValueError(f"{name} must be (low, high) with {floor:g} {'<=' if floor_allowed else '<'} "
                             f"low < high, got {tuple(bound)}")
        return low, high

    def clipped_timing(self, params: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None, torch.Tensor]:
        """:meth:`split_timing` with the learned duration and delay clamped into their bounds."""
        tau, delay, shape = self.split_timing(params)
        if tau is not None and self.tau_bound is not None:
            tau = tau.clamp(*self.tau_bound)
        if delay is not None and self.delay_bound is not None:
            delay = delay.clamp(*self.delay_bound)
        return tau, delay, shape

    def timing_violation(self, params: torch.Tensor) -> torch.Tensor:
        """``[*]``: summed distance of the learned duration and delay outside their bounds
        (0 inside, and for a timing without bounds)."""
        tau, delay, _ = self.split_timing(params)
        total = params.new_zeros(params.shape[:-1])
        for value, bound in ((tau, self.tau_bound), (delay, self.delay_bound)):
            if value is not None and bound is not None:
                total = total + (value - bound[1]).clamp(min=0) + (bound[0] - value).clamp(min=0)
        return total

    @property
    def dtype(self) -> torch.dtype:
        return self.table.dtype

    @property
    def max_time(self) -> float:
        """Latest time that can be evaluated."""
        return self.phase.delay + self.precompute_length * self.tau

    def control_times(self, init_time: torch.Tensor, num_steps: int) -> torch.Tensor:
        """Times of the control steps ``t_k = t0 + (k + 1) dt``, ``k = 0..num_steps-1``: ``[*, num_steps]``."""
        if int(num_steps) != num_steps or num_steps < 1:
            raise ValueError(f"num_steps must be an integer >= 1, got {num_steps}")
        steps = torch.arange(1, int(num_steps) + 1, dtype=init_time.dtype, device=init_time.device)
        return init_time[..., None] + self.dt * steps

    # --------------------------------------------------------------- checking
    def _check_tensor(self, name: str, value: torch.Tensor) -> None:
        if not isinstance(value, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
        if value.dtype != self.dtype:
            raise TypeError(
                f"{name} has dtype {value.dtype} but the ProDMP tables are {self.dtype}; "
                "convert the input or the module (e.g. module.to(dtype))"
            )
        if value.device != self.table.device:
            raise ValueError(f"{name} is on {value.device} but the ProDMP is on {self.table.device}")
        # A sum is non-finite whenever an entry is; the full check runs only to confirm.
        if not torch.isfinite(value.sum()) and not torch.isfinite(value).all():
            raise ValueError(f"{name} contains non-finite values (nan or inf)")

    def _check_timing(self, tau, delay) -> None:
        if tau is not None and not bool((tau > 0).all()):
            raise ValueError(f"the learned duration tau must be > 0, got min {float(tau.min()):.6g}")
        if delay is not None and not bool((delay >= 0).all()):
            raise ValueError(f"the learned delay must be >= 0, got min {float(delay.min()):.6g}")

    def _check_linear(self) -> None:
        if self.num_timing_params:
            raise ValueError(
                "with a learned duration or delay (learn_tau / learn_delay) the trajectory is not "
                "linear in the parameters: its Gaussian marginals (TCE's segment likelihood) are "
                "not available; sample parameters and call trajectory() instead"
            )

    def _check_boundary(self, init_time, init_pos, init_vel, delay=None) -> None:
        for name, value in (("init_time", init_time), ("init_pos", init_pos), ("init_vel", init_vel)):
            self._check_tensor(name, value)
        for name, value in (("init_pos", init_pos), ("init_vel", init_vel)):
            if value.ndim < 1 or value.shape[-1] != self.num_dof:
                raise ValueError(
                    f"{name} must have shape [*, num_dof={self.num_dof}], got {tuple(value.shape)}"
                )
        try:
            torch.broadcast_shapes(init_time.shape, init_pos.shape[:-1], init_vel.shape[:-1])
        except RuntimeError as err:
            raise ValueError(
                f"init_time {tuple(init_time.shape)}, init_pos {tuple(init_pos.shape)} and init_vel "
                f"{tuple(init_vel.shape)} have incompatible batch shapes"
            ) from err
        delay = self.phase.delay if delay is None else delay
        if isinstance(delay, torch.Tensor) or delay > 0:
            waiting = (init_time < delay).unsqueeze(-1)
            if bool((waiting & (init_vel != 0)).any()):
                raise ValueError(
                    "init_vel must be zero where init_time < delay: the movement rests until the "
                    "delay has passed"
                )

    def _check_params(self, name: str, params: torch.Tensor) -> None:
        self._check_tensor(name, params)
        if params.ndim < 1 or params.shape[-1] != self.num_params:
            raise ValueError(
                f"{name} must have shape [*, num_params={self.num_params}] "
                f"(num_dof={self.num_dof} x {self.params_per_dof}), got {tuple(params.shape)}"
            )

    def _check_gaussian(self, loc: torch.Tensor, scale_tril: torch.Tensor, reg: float = 0.0) -> None:
        self._check_params("loc", loc)
        self._check_tensor("scale_tril", scale_tril)
        if scale_tril.ndim < 2 or scale_tril.shape[-2:] != (self.num_params, self.num_params):
            raise ValueError(
                f"scale_tril must have shape [*, {self.num_params}, {self.num_params}], "
                f"got {tuple(scale_tril.shape)}"
            )
        if not reg >= 0:
            raise ValueError(f"reg must be >= 0, got {reg}")

    @staticmethod
    def _check_reg_scope(reg_scope: str) -> None:
        if reg_scope not in REG_SCOPES:
            raise ValueError(f"reg_scope must be one of {REG_SCOPES}, got {reg_scope!r}")

    # ------------------------------------------------------------------ maths
    def _interpolate(self, times: torch.Tensor, tau: torch.Tensor | None = None,
                     delay: torch.Tensor | None = None) -> torch.Tensor:
        """Grid functions at ``times`` ``[*, T]`` -> ``[*, T, C]`` by linear interpolation
        (``tau``, ``delay``: per-sample timing ``[*]``, else the constructor's)."""
        if tau is None and delay is None:
            scaled = self.phase.scaled_time(times)
        else:
            tau = self.phase.tau if tau is None else tau.unsqueeze(-1)
            delay = self.phase.delay if delay is None else delay.unsqueeze(-1)
            scaled = torch.clamp((times - delay) / tau, min=0.0)
        index = scaled / self._grid_step
        last = self.table.shape[0] - 1
        if self.validate_args and bool((index > last + 1e-6).any()):
            raise ValueError(
                f"times up to {float(times.max()):.6g} are past the precomputed range "
                f"(max_time = delay + precompute_length * tau = {self.max_time:.6g}); "
                "increase precompute_length"
            )
        lower = index.detach().floor().clamp(0, last - 1).long()
        frac = (index - lower.to(index.dtype)).unsqueeze(-1)
        return torch.lerp(self.table[lower], self.table[lower + 1], frac)

    def linear_map(
        self,
        times: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        derivative: bool = False,
        tau: torch.Tensor | None = None,
        delay: torch.Tensor | None = None,
    ) -> LinearMap:
        """Affine map parameters -> positions (or velocities with ``derivative=True``).

        Args:
            times: ``[*, T]`` evaluation times.
            init_time: ``[*]`` boundary time ``t0``.
            init_pos, init_vel: ``[*, D]`` position and velocity at ``t0``.
            derivative: return the map of velocities instead of positions.
            tau, delay: ``[*]`` per-sample timing (learned timing, see :meth:`split_timing`);
                the map is then one of the shape parameters only.

        Returns:
            :class:`LinearMap` with ``basis`` ``[*, T, G]`` and ``offset`` ``[*, T, D]``.
        """
        if self.validate_args:
            self._check_tensor("times", times)
            self._check_boundary(init_time, init_pos, init_vel, delay)
            self._check_timing(tau, delay)
            if times.ndim < 1:
                raise ValueError(f"times must have shape [*, T], got {tuple(times.shape)}")
        values = self._interpolate(times, tau, delay)  # [*, T, C]
        start = self._interpolate(init_time.unsqueeze(-1), tau, delay)  # [*, 1, C]
        scale = self.tau if tau is None else tau[..., None, None]
        y1, y2, dy1, dy2 = values[..., 0], values[..., 1], values[..., 2], values[..., 3]
        y1_0, y2_0, dy1_0, dy2_0 = start[..., 0], start[..., 1], start[..., 2], start[..., 3]
        det = y1_0 * dy2_0 - y2_0 * dy1_0
        ncol = self._num_columns
        phi0 = start[..., 4 : 4 + ncol]
        dphi0 = start[..., 4 + ncol : 4 + 2 * ncol]
        if derivative:
            xi1 = (dy2_0 * dy1 - dy1_0 * dy2) / det
            xi2 = (y1_0 * dy2 - y2_0 * dy1) / det
            phi = values[..., 4 + ncol : 4 + 2 * ncol]
        else:
            xi1 = (dy2_0 * y1 - dy1_0 * y2) / det
            xi2 = (y1_0 * y2 - y2_0 * y1) / det
            phi = values[..., 4 : 4 + ncol]
        basis = phi - xi1.unsqueeze(-1) * phi0 - xi2.unsqueeze(-1) * dphi0  # [*, T, B+1]
        offset = xi1.unsqueeze(-1) * init_pos.unsqueeze(-2) + xi2.unsqueeze(-1) * (
            scale * init_vel.unsqueeze(-2)
        )
        if self.relative_goal:
            offset = offset + basis[..., -1:] * init_pos.unsqueeze(-2)
        basis = basis[..., self.active_columns] * self.active_scale
        if derivative:
            basis, offset = basis / scale, offset / scale
        return LinearMap(basis, offset)

    def trajectory(
        self,
        params: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        times: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Positions and velocities ``[*, T, D]`` for parameters ``[*, P]`` at ``times`` ``[*, T]``
        (a learned duration and delay clamped into ``tau_bound`` / ``delay_bound`` first)."""
        if self.validate_args:
            self._check_params("params", params)
        tau, delay, shape = self.clipped_timing(params)
        pos = self.linear_map(times, init_time, init_pos, init_vel, tau=tau, delay=delay).apply(shape)
        vel = self.linear_map(times, init_time, init_pos, init_vel, derivative=True, tau=tau,
                              delay=delay).apply(shape)
        return pos, vel

    def marginal_mean_cov(
        self,
        times: torch.Tensor,
        loc: torch.Tensor,
        scale_tril: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        derivative: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean ``[*, D*M]`` and covariance ``[*, D*M, D*M]`` of the trajectory at ``M`` times.

        For ``w ~ N(loc, L L^T)`` the values at ``times`` ``[*, M]`` are Gaussian with mean
        ``H loc + c`` and covariance ``(H L)(H L)^T``; the vector is ordered DoF-major
        (``[d0(t_1), .., d0(t_M), d1(t_1), ..]``, see :meth:`flatten_dof_major`). Only this small
        covariance is formed. ``scale_tril`` is ``[*, P, P]`` or ``[P, P]`` shared by the batch.
        """
        self._check_linear()
        if self.validate_args:
            self._check_gaussian(loc, scale_tril)
        lmap = self.linear_map(times, init_time, init_pos, init_vel, derivative=derivative)
        mean = self.flatten_dof_major(lmap.apply(loc))
        projected = self._project_factor(lmap.basis, scale_tril)  # [*, M, D, P]
        projected = projected.transpose(-3, -2).flatten(-3, -2)  # [*, D*M, P]
        return mean, projected @ projected.transpose(-1, -2)

    def _project_factor(self, basis: torch.Tensor, scale_tril: torch.Tensor) -> torch.Tensor:
        """``H L`` per time and DoF: ``basis`` ``[*, M, G]``, ``scale_tril`` ``[*, P, P]`` -> ``[*, M, D, P]``.

        One matmul per batch element ``[M, G] @ [G, D*P]``: the rows of ``L`` are regrouped by
        basis index so the block-diagonal ``H`` is never formed.
        """
        num_dof, per_dof, num_params = self.num_dof, self.params_per_dof, self.num_params
        grouped = scale_tril.unflatten(-2, (num_dof, per_dof)).transpose(-3, -2)  # [*, G, D, P]
        grouped = grouped.reshape(*grouped.shape[:-3], per_dof, num_dof * num_params)
        return (basis @ grouped).unflatten(-1, (num_dof, num_params))

    def marginal_distribution(
        self,
        times: torch.Tensor,
        loc: torch.Tensor,
        scale_tril: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        reg: float = 1e-4,
        derivative: bool = False,
        reg_scope: str = "each",
    ) -> MultivariateNormal:
        """Gaussian of the trajectory values at ``M`` times for ``w ~ N(loc, L L^T)``.

        Mean and covariance as in :meth:`marginal_mean_cov` (event ``D*M``, DoF-major). Because
        the boundary condition pins the trajectory, ``reg * max(diag)`` (detached) is added to
        the diagonal; ``reg_scope`` says over what the maximum runs (:data:`REG_SCOPES`).

        Args:
            times: ``[*, M]``.
            loc: ``[*, P]`` parameter mean.
            scale_tril: ``[*, P, P]`` Cholesky factor of the parameter covariance (or ``[P, P]``
                shared by the whole batch).
            init_time, init_pos, init_vel: boundary condition, ``[*]``, ``[*, D]``, ``[*, D]``.
            reg: relative diagonal regularisation (>= 0).
            derivative: velocities instead of positions.
            reg_scope: ``"each"`` (every distribution of the batch its own maximum) or
                ``"batch"`` (one maximum over the whole batch).
        """
        if self.validate_args:  # the rest is checked by marginal_mean_cov
            if not reg >= 0:
                raise ValueError(f"reg must be >= 0, got {reg}")
            self._check_reg_scope(reg_scope)
        mean, cov = self.marginal_mean_cov(
            times, loc, scale_tril, init_time, init_pos, init_vel, derivative=derivative
        )
        return self._gaussian(mean, cov, reg, reg_scope)

    def segment_distribution(
        self,
        segment_times: torch.Tensor,
        loc: torch.Tensor,
        scale_tril: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
        reg: float = 1e-4,
        reg_scope: str = "each",
    ) -> MultivariateNormal:
        """Joint Gaussian of the positions at the two boundary times of each segment.

        Args:
            segment_times: ``[*, K, 2]`` start and end time of ``K`` segments.
            loc: ``[*, P]``; scale_tril: ``[*, P, P]`` or shared ``[P, P]``.
            init_time, init_pos, init_vel: ``[*]``, ``[*, D]``, ``[*, D]``.
            reg: relative diagonal regularisation.
            reg_scope: ``"each"``: ``reg`` times each segment's own largest variance;
                ``"batch"``: times the largest variance of all segments of all episodes.

        Returns:
            MultivariateNormal with batch ``[*, K]`` and event ``2 D`` (DoF-major: use
            ``ProDMP.flatten_dof_major(positions)`` on sampled positions ``[*, K, 2, D]``).
        """
        basis = self.segment_basis(segment_times, init_time, init_pos, init_vel)
        return self.segment_distribution_from(basis, loc, scale_tril, reg, reg_scope)

    def segment_basis(
        self,
        segment_times: torch.Tensor,
        init_time: torch.Tensor,
        init_pos: torch.Tensor,
        init_vel: torch.Tensor,
    ) -> SegmentBasis:
        """The part of :meth:`segment_distribution` that does not depend on the Gaussian.

        Computed once, it serves any number of Gaussians over the same segments
        (:meth:`segment_distribution_from`), e.g. the policy epochs of one iteration.
        """
        self._check_linear()
        if segment_times.ndim < 2 or segment_times.shape[-1] != 2:
            raise ValueError(f"segment_times must have shape [*, K, 2], got {tuple(segment_times.shape)}")
        num_segments = segment_times.shape[-2]
        contiguous = num_segments > 1 and torch.equal(
            segment_times[..., 1:, 0], segment_times[..., :-1, 1]
        )
        if contiguous:  # consecutive segments share boundaries: K + 1 distinct times
            rows = torch.cat([segment_times[..., 0], segment_times[..., -1:, 1]], dim=-1)
        else:
            rows = segment_times.flatten(-2, -1)
        lmap = self.linear_map(rows, init_time, init_pos, init_vel)
        h = lmap.basis  # [*, R, G]
        # h at the other boundary of the segment that starts (or ends) at each row
        if contiguous:
            h_partner = h.roll(-1, dims=-2)
        else:
            h_partner = h.unflatten(-2, (num_segments, 2)).flip(-2).flatten(-3, -2)
        return SegmentBasis(lmap, torch.stack([h, h_partner], dim=-1), contiguous,
                            self._segment_block_index(h.device))

    def segment_distribution_from(
        self, basis: SegmentBasis, loc: torch.Tensor, scale_tril: torch.Tensor, reg: float = 1e-4,
        reg_scope: str = "each",
    ) -> MultivariateNormal:
        """:meth:`segment_distribution` from a precomputed :meth:`segment_basis`."""
        self._check_linear()
        if self.validate_args:
            self._check_gaussian(loc, scale_tril, reg)
            self._check_reg_scope(reg_scope)
        start, end = basis.boundary_slices()
        h = basis.lmap.basis
        values = basis.lmap.apply(loc)  # [*, R, D]
        mean = torch.stack([values[..., start, :], values[..., end, :]], dim=-2)  # [*, K, 2, D]

        # cov((t, d), (t', e)) = h(t)^T Sigma_de h(t') with Sigma = L L^T, regrouped so that one
        # matmul gives u(t) = h(t)^T Sigma_de for every DoF pair; the [D*T, P] map is never formed.
        num_dof, per_dof = self.num_dof, self.params_per_dof
        sigma = scale_tril @ scale_tril.transpose(-1, -2)
        sigma = sigma.unflatten(-1, (num_dof, per_dof)).unflatten(-3, (num_dof, per_dof))
        sigma = sigma.movedim(-3, -4).flatten(-3, -1)  # [*, G, D*D*G]
        u = (h @ sigma).unflatten(-1, (num_dof * num_dof, per_dof))  # [*, R, D*D, G]
        both = u @ basis.pair  # [*, R, D*D, 2]: same row, partner row
        both = both.unflatten(-2, (num_dof, num_dof))
        same, c_ab = both[..., 0], both[..., start, :, :, 1]
        blocks = torch.stack(  # [*, K, 4, D, D]: blocks (m, n) = (0,0), (0,1), (1,0), (1,1)
            [same[..., start, :, :], c_ab, c_ab.transpose(-1, -2), same[..., end, :, :]], dim=-3
        )
        cov = blocks.flatten(-3, -1)[..., basis.block_index]
        cov = cov.unflatten(-1, (2 * num_dof, 2 * num_dof))
        return self._gaussian(self.flatten_dof_major(mean), cov, reg, reg_scope)

    def _segment_block_index(self, device: torch.device) -> torch.Tensor:
        """Flat index taking the four ``[D, D]`` time blocks to the DoF-major ``[2D, 2D]`` layout."""
        d = self.num_dof
        entry = torch.arange(2 * d, device=device)
        dof, time = entry // 2, entry % 2  # DoF-major event: entry = 2 * dof + time
        block = 2 * time[:, None] + time[None, :]
        return (block * d * d + dof[:, None] * d + dof[None, :]).flatten()

    def _gaussian(self, mean: torch.Tensor, cov: torch.Tensor, reg: float, reg_scope: str = "each"
                  ) -> MultivariateNormal:
        """MultivariateNormal with ``reg * max(max(diag), 1e-12)`` (detached) added to the
        covariance diagonal, the maximum over each covariance's own diagonal or, for
        ``reg_scope="batch"``, over every diagonal entry of the batch. The floor gives a Gaussian
        to segments the parameters cannot move (times before the delay, where the covariance is
        0); their likelihood then does not depend on the parameters, so their ratio is 1."""
        if reg > 0:
            diag = cov.diagonal(dim1=-2, dim2=-1)
            largest = diag.detach().amax() if reg_scope == "batch" else diag.detach().amax(-1, keepdim=True)
            diag.add_(reg * largest.clamp_min(DEGENERATE_VARIANCE))
        chol, info = torch.linalg.cholesky_ex(cov)
        if self.validate_args and bool((info > 0).any()):
            raise ValueError(
                "the trajectory covariance is not positive definite; use reg > 0 or a "
                "non-degenerate scale_tril"
            )
        # the factor is left unexpanded (e.g. [K, 2D, 2D] shared by the batch): log_prob then
        # solves once per factor with every episode as a right-hand side
        return MultivariateNormal(mean, scale_tril=chol, validate_args=False)

    @staticmethod
    def flatten_dof_major(values: torch.Tensor) -> torch.Tensor:
        """``[*, M, D]`` values -> ``[*, D*M]`` vector ordered DoF-major (event layout of the marginals)."""
        return values.transpose(-1, -2).flatten(-2, -1)

    forward = trajectory

    def extra_repr(self) -> str:
        return (
            f"num_dof={self.num_dof}, num_basis={self.num_basis}, num_params={self.num_params}, "
            f"{self.phase}, dt={self.dt}, relative_goal={self.relative_goal}, "
            f"disable_goal={self.disable_goal}, disable_weights={self.disable_weights}"
        )
