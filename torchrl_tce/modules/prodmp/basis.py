"""Basis functions of a ProDMP: normalised RBFs in phase space and the precomputed
position / velocity bases of the integral (closed-form) DMP solution."""

from __future__ import annotations

import torch

from torchrl_tce.modules.prodmp.phase import ExpDecayPhase


class NormalizedRBFBasis:
    """Normalised radial basis functions placed in phase space.

    ``num_basis`` centres are spaced evenly in time over
    ``[delay - n_out * d, delay + tau + n_out * d]`` with ``d = tau / (num_basis - 2 n_out - 1)``
    and mapped to phase; bandwidth ``h_i = factor / (c_{i+1} - c_i)^2`` uses the phase spacing to
    the next centre (a virtual one beyond the last). With two basis functions the last spacing is
    doubled. Values are normalised by their sum when ``num_basis > 1``.

    Args:
        phase: the phase generator.
        num_basis: number of basis functions (>= 1).
        bandwidth_factor: ``basis_bandwidth_factor`` (> 0).
        num_basis_outside: basis functions placed outside ``[delay, delay + tau]`` on each side.

    Example:
        >>> import torch
        >>> rbf = NormalizedRBFBasis(ExpDecayPhase(tau=1.0), num_basis=4)
        >>> values = rbf(torch.linspace(0, 1, 5, dtype=torch.float64))
        >>> values.shape, bool(torch.allclose(values.sum(-1), torch.ones(5, dtype=torch.float64)))
        (torch.Size([5, 4]), True)
    """

    def __init__(
        self,
        phase: ExpDecayPhase,
        num_basis: int,
        bandwidth_factor: float = 3.0,
        num_basis_outside: int = 0,
    ) -> None:
        if int(num_basis) != num_basis or num_basis < 1:
            raise ValueError(f"num_basis must be an integer >= 1, got {num_basis}")
        if int(num_basis_outside) != num_basis_outside or num_basis_outside < 0:
            raise ValueError(f"num_basis_outside must be an integer >= 0, got {num_basis_outside}")
        if not bandwidth_factor > 0:
            raise ValueError(f"basis_bandwidth_factor must be > 0, got {bandwidth_factor}")
        num_basis, num_basis_outside = int(num_basis), int(num_basis_outside)
        self.phase = phase
        self.num_basis = num_basis
        tau, delay = phase.tau, phase.delay
        if num_basis > 1:
            inner = num_basis - 2 * num_basis_outside - 1
            if inner <= 0:
                raise ValueError(
                    "num_basis_outside is too large: num_basis - 2 * num_basis_outside - 1 must be "
                    f"> 0, got num_basis={num_basis}, num_basis_outside={num_basis_outside}"
                )
            spacing = tau / inner
            centres_t = torch.linspace(
                delay - num_basis_outside * spacing,
                delay + tau + num_basis_outside * spacing,
                num_basis,
                dtype=torch.float64,
            )
            centres_t = torch.cat([centres_t, centres_t[-1:] + (centres_t[1] - centres_t[0])])
            centres_p = phase.phase_of_scaled_time((centres_t - delay) / tau)
            gaps = centres_p[1:] - centres_p[:-1]
            if num_basis == 2:
                gaps[-1] = gaps[-1] * 2
            self.centres = centres_p[:-1]
        else:
            self.centres = phase.phase_of_scaled_time(torch.tensor([0.5], dtype=torch.float64))
            gaps = torch.ones(1, dtype=torch.float64)
        self.bandwidths = bandwidth_factor / gaps**2

    def of_phase(self, phase_values: torch.Tensor) -> torch.Tensor:
        """Basis values ``[*, num_basis]`` at phase values ``[*]``."""
        centres = self.centres.to(phase_values)
        bandwidths = self.bandwidths.to(phase_values)
        values = torch.exp(-0.5 * bandwidths * (phase_values[..., None] - centres) ** 2)
        if self.num_basis > 1:
            values = values / values.sum(-1, keepdim=True)
        return values

    def __call__(self, times: torch.Tensor) -> torch.Tensor:
        """Basis values ``[*, num_basis]`` at times ``[*]``."""
        return self.of_phase(self.phase.phase(times))


def cumulative_trapezoid(values: torch.Tensor, dx: float, dim: int = 0) -> torch.Tensor:
    """Cumulative trapezoid integral along ``dim`` starting at 0 (same length as the input)."""
    values = values.movedim(dim, 0)
    increments = 0.5 * dx * (values[1:] + values[:-1])
    result = torch.cat([torch.zeros_like(values[:1]), torch.cumsum(increments, dim=0)])
    return result.movedim(0, dim)


class ProDMPBasis:
    """Position and velocity bases of a ProDMP on a grid of scaled time ``[0, length]``.

    On the grid (step ``1 / round(tau / dt)`` in scaled time) it holds the homogeneous solutions
    ``y1 = exp(-alpha s / 2)``, ``y2 = s y1`` and their derivatives, and the particular-solution
    basis of the weights ``p2 y2 - p1 y1`` (``p1, p2`` by cumulative trapezoid integration of
    ``s^k exp(alpha s / 2) x(s) phi(s)``) with the goal basis
    ``1 - (1 + alpha s / 2) exp(-alpha s / 2)`` as last column. Derivatives are with respect to
    scaled time. Everything is computed in float64 and in one vectorised pass.

    Args:
        rbf: the normalised RBF basis (carries the phase).
        alpha: DMP stiffness (``beta = alpha / 4``, critically damped).
        dt: control time step; sets the grid resolution.
        length: extent of the grid in scaled time (``precompute_length``).

    Example:
        >>> basis = ProDMPBasis(NormalizedRBFBasis(ExpDecayPhase(tau=2.0), 8), alpha=10, dt=0.02)
        >>> basis.pos_basis.shape  # grid points x (basis + goal)
        torch.Size([601, 9])
    """

    def __init__(self, rbf: NormalizedRBFBasis, alpha: float, dt: float, length: float = 6.0):
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if not length > 0:
            raise ValueError(f"precompute_length must be > 0, got {length}")
        phase = rbf.phase
        steps_per_unit = round(phase.tau / dt)
        if steps_per_unit < 1:
            raise ValueError(f"dt={dt} must not exceed tau={phase.tau}")
        num_points = int(round(length * steps_per_unit)) + 1
        self.alpha = float(alpha)
        self.length = float(length)
        self.step = 1.0 / steps_per_unit
        s = torch.arange(num_points, dtype=torch.float64) * self.step
        self.scaled_times = s
        half = 0.5 * self.alpha
        y1 = torch.exp(-half * s)
        y2 = s * y1
        self.y1, self.y2 = y1, y2
        self.dy1 = -half * y1
        self.dy2 = y1 - half * y2

        forcing = phase.phase_of_scaled_time(s)[:, None] * rbf.of_phase(
            phase.phase_of_scaled_time(s)
        )
        growth = torch.exp(half * s)[:, None]
        p1 = cumulative_trapezoid(s[:, None] * growth * forcing, self.step)
        p2 = cumulative_trapezoid(growth * forcing, self.step)
        goal_pos = 1.0 - (1.0 + half * s) * y1
        goal_vel = half * half * s * y1
        self.pos_basis = torch.cat([p2 * y2[:, None] - p1 * y1[:, None], goal_pos[:, None]], -1)
        self.vel_basis = torch.cat(
            [p2 * self.dy2[:, None] - p1 * self.dy1[:, None], goal_vel[:, None]], -1
        )

    @property
    def num_points(self) -> int:
        return self.scaled_times.numel()

    def auto_scale_factors(self) -> torch.Tensor:
        """``1 / max`` of each position basis column on the grid (``auto_scale_basis``)."""
        return 1.0 / self.pos_basis.max(dim=0).values

    def table(self) -> torch.Tensor:
        """All grid functions stacked ``[N, 4 + 2 G]``: y1, y2, dy1, dy2, pos basis, vel basis."""
        general = torch.stack([self.y1, self.y2, self.dy1, self.dy2], dim=-1)
        return torch.cat([general, self.pos_basis, self.vel_basis], dim=-1)
