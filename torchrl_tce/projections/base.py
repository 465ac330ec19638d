"""Common interface of the trust-region projection layers.

A projection maps the network's Gaussian ``N(loc, Sigma)`` (``Sigma = L L^T``) onto the trust
region around the old policy ``N(old_loc, Sigma_o)``, with separate bounds on the mean part and
the covariance part of a distance ``d = d_mean + d_cov`` (Otto et al., 2021):

- mean: every distance used here is a quadratic form in ``loc - old_loc``; where
  ``d_mean > eps_mean`` the difference is shrunk by ``sqrt(eps_mean / d_mean)``, which is
  ``mu~ = (mu + omega mu_o) / (1 + omega)`` with ``omega = sqrt(d_mean / eps_mean) - 1``;
- covariance: subclass specific, applied only to the rows whose bound is violated (identity and
  identity gradient elsewhere);
- optional entropy control afterwards (:mod:`torchrl_tce.projections.entropy`).

Shapes: ``loc`` / ``old_loc`` ``[*B, n]``; full scales ``[*C, n, n]`` (lower triangular, only the
lower triangle is read), diagonal scales (std vectors, ``diagonal=True``) ``[*C, n]``. The scale
batch shape ``C`` is either ``B`` (contextual covariance, one per row) or any shape that
broadcasts to ``B``, e.g. ``()`` for a shared, non-contextual covariance, which is then projected
once and broadcast by the caller.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar, NamedTuple

import torch
from torch import Tensor, nn

from torchrl_tce.projections.entropy import EntropySchedule, entropy_projection
from torchrl_tce.projections.gaussian import gaussian_entropy, kl_cov, kl_mean

__all__ = ["ProjectionResult", "BaseProjection", "IdentityProjection"]


class ProjectionResult(NamedTuple):
    """Output of a projection layer.

    Attributes:
        loc: projected mean, same shape as the input ``loc``.
        scale_tril: projected Cholesky factor (the std vector for diagonal projections), same
            shape as the input scale.
        diagnostics: detached 0-dim tensors: ``kl_mean_before``, ``kl_mean_after``,
            ``kl_cov_before``, ``kl_cov_after`` (means over rows of the KL parts against the
            old policy), ``mean_dist_*`` / ``cov_dist_*`` (the same in the projection's own
            metric), ``frac_mean_projected``, ``frac_cov_projected``, ``solver_iterations``,
            ``max_violation`` (largest relative excess ``(d_after - eps) / eps`` over rows and
            both parts, clamped at 0) and, with entropy control, ``entropy_bound``,
            ``entropy_after`` and ``frac_entropy_projected``.
    """

    loc: Tensor
    scale_tril: Tensor
    diagnostics: dict[str, Tensor]


def _check_positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a float, got {type(value).__name__}")
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite float, got {value}")
    return float(value)


class BaseProjection(nn.Module):
    """Base class of the projection layers (see the module docstring for the conventions).

    Subclasses implement :meth:`mean_distance`, :meth:`cov_distance` and
    :meth:`_project_cov_rows`; they may override :meth:`_cov_prepare` to share work between the
    distance and the projection.

    Args:
        eps_mean: bound on the mean part of the distance (> 0).
        eps_cov: bound on the covariance part of the distance (> 0).
        diagonal: scales are std vectors ``[*, n]`` instead of Cholesky factors ``[*, n, n]``.
        entropy_schedule: optional entropy lower bound ``beta(step)``; used when ``step`` is
            passed to :meth:`forward`.
        trust_region_coef: ``beta_TR``, the factor of :meth:`trust_region_loss`.
        cov_compute_dtype: dtype of the covariance projection for lower-precision inputs
            (default float64: float32 inputs are projected in float64 and cast back, which keeps
            the bound accurate to ~1e-4 relative even for condition numbers ~1e6; ``None``
            computes in the input dtype, faster on GPUs but much less accurate when
            ill-conditioned). The mean part always uses the input dtype.
        validate_args: check shapes, dtypes, devices, finiteness and positive scale diagonals.
    """

    name: ClassVar[str] = "base"
    #: whether the projection's own distance is the KL divergence (then not computed twice).
    _distance_is_kl: ClassVar[bool] = False
    #: whether the old full scale is only read through its lower triangle (then an old scale
    #: that needs no gradient is not copied by ``tril``).
    _old_scale_lower_only: ClassVar[bool] = False

    def __init__(
        self,
        eps_mean: float,
        eps_cov: float,
        *,
        diagonal: bool = False,
        entropy_schedule: EntropySchedule | None = None,
        trust_region_coef: float = 1.0,
        cov_compute_dtype: torch.dtype | None = torch.float64,
        validate_args: bool = True,
    ) -> None:
        super().__init__()
        self.eps_mean = _check_positive("eps_mean", eps_mean)
        self.eps_cov = _check_positive("eps_cov", eps_cov)
        if entropy_schedule is not None and not isinstance(entropy_schedule, EntropySchedule):
            raise TypeError(
                f"entropy_schedule must be an EntropySchedule, got {type(entropy_schedule).__name__}"
            )
        if not isinstance(trust_region_coef, (int, float)) or trust_region_coef < 0:
            raise ValueError(f"trust_region_coef must be a float >= 0, got {trust_region_coef}")
        self.diagonal = bool(diagonal)
        self.entropy_schedule = entropy_schedule
        self.trust_region_coef = float(trust_region_coef)
        if cov_compute_dtype is not None and (
            not isinstance(cov_compute_dtype, torch.dtype) or not cov_compute_dtype.is_floating_point
        ):
            raise TypeError(f"cov_compute_dtype must be a floating torch.dtype or None, got {cov_compute_dtype}")
        self.cov_compute_dtype = cov_compute_dtype
        self.validate_args = bool(validate_args)

    # ----------------------------------------------------------------- subclass hooks
    def mean_distance(self, loc: Tensor, old_loc: Tensor, old_scale: Tensor) -> Tensor:
        """Mean part of the distance, shape = broadcast batch shape (default: KL mean part)."""
        return kl_mean(loc, old_loc, old_scale, self.diagonal)

    def cov_distance(self, scale: Tensor, old_scale: Tensor) -> Tensor:
        """Covariance part of the distance, shape = scale batch shape."""
        raise NotImplementedError

    def _cov_prepare(self, scale: Tensor, old_scale: Tensor) -> tuple[Tensor, Any]:
        """Covariance distance ``[R]`` of flattened rows plus row-indexable data for the solver."""
        return self.cov_distance(scale, old_scale), None

    def _project_cov_rows(
        self, scale: Tensor, old_scale: Tensor, distance: Tensor, aux: Any
    ) -> tuple[Tensor, int, Tensor | None]:
        """Project rows ``[R', ...]`` whose bound is violated.

        Returns ``(scale~, iterations, distance after)``; the distance may be ``None``, in which
        case it is recomputed from ``scale~``.
        """
        raise NotImplementedError

    # ----------------------------------------------------------------- public API
    def distance(
        self, loc: Tensor, scale: Tensor, old_loc: Tensor, old_scale: Tensor
    ) -> tuple[Tensor, Tensor]:
        """``(d_mean, d_cov)`` of the new policy from the old one, in this projection's metric."""
        if not self.diagonal:
            scale, old_scale = torch.tril(scale), torch.tril(old_scale)
        return self.mean_distance(loc, old_loc, old_scale), self.cov_distance(scale, old_scale)

    def trust_region_loss(
        self, loc: Tensor, scale_tril: Tensor, proj_loc: Tensor, proj_scale_tril: Tensor
    ) -> Tensor:
        """``beta_TR * mean_rows[d_mean(pi, sg(pi~)) + d_cov(pi, sg(pi~))]``.

        Pulls the network's output ``pi`` towards its (detached) projection ``pi~`` so that the
        unprojected policy stays inside the trust region.

        Example:
            >>> proj = make_projection("kl", eps_mean=0.01, eps_cov=0.001)  # doctest: +SKIP
            >>> res = proj(loc, L, old_loc, old_L)  # doctest: +SKIP
            >>> loss = proj.trust_region_loss(loc, L, res.loc, res.scale_tril)  # doctest: +SKIP
        """
        if self.validate_args:
            self._validate(loc, scale_tril, proj_loc, proj_scale_tril, names=("proj_loc", "proj_scale_tril"))
        d_mean, d_cov = self.distance(
            loc, scale_tril, proj_loc.detach(), proj_scale_tril.detach()
        )
        return self.trust_region_coef * (d_mean.mean() + d_cov.mean())

    def forward(
        self,
        loc: Tensor,
        scale_tril: Tensor,
        old_loc: Tensor,
        old_scale_tril: Tensor,
        *,
        step: int | None = None,
        entropy_bound: float | Tensor | None = None,
    ) -> ProjectionResult:
        """Project ``N(loc, scale_tril)`` onto the trust region around the old policy.

        Args:
            loc: new mean ``[*B, n]``.
            scale_tril: new Cholesky factor ``[*C, n, n]`` (std vector ``[*C, n]`` if diagonal).
            old_loc: old mean, same shape as ``loc``.
            old_scale_tril: old scale, same shape as ``scale_tril``.
            step: training step for the entropy schedule (ignored without one).
            entropy_bound: explicit entropy lower bound (overrides the schedule).

        Returns:
            A :class:`ProjectionResult`.
        """
        if self.validate_args:
            self._validate(loc, scale_tril, old_loc, old_scale_tril)
        scale_tril, old_scale_tril = self._lower(scale_tril, old_scale_tril)
        diagnostics: dict[str, Tensor] = {}
        proj_loc = self._project_mean(loc, old_loc, old_scale_tril, diagnostics)
        proj_scale = self._project_cov(scale_tril, old_scale_tril, diagnostics)
        proj_scale = self._entropy_control(proj_scale, step, entropy_bound, diagnostics, loc)
        self._finish_diagnostics(diagnostics, loc.dtype, loc.device)
        return ProjectionResult(proj_loc, proj_scale, diagnostics)

    # ----------------------------------------------------------------- internals
    def _entropy_control(
        self,
        scale: Tensor,
        step: int | None,
        entropy_bound: float | Tensor | None,
        diagnostics: dict[str, Tensor],
        like: Tensor,
    ) -> Tensor:
        """Entropy projection of ``scale`` onto the explicit bound, else the schedule's bound at
        ``step`` (unchanged without either); adds its diagnostics in ``like``'s dtype/device."""
        if entropy_bound is None and step is not None and self.entropy_schedule is not None:
            entropy_bound = self.entropy_schedule(step)
        if entropy_bound is None:
            return scale
        scale, mask = entropy_projection(scale, entropy_bound, self.diagonal)
        with torch.no_grad():
            diagnostics["entropy_bound"] = torch.as_tensor(
                entropy_bound, dtype=like.dtype, device=like.device
            ).mean()
            diagnostics["entropy_after"] = gaussian_entropy(scale, self.diagonal).mean()
            diagnostics["frac_entropy_projected"] = mask.to(like.dtype).mean()
        return scale

    def _lower(self, scale: Tensor, old_scale: Tensor) -> tuple[Tensor, Tensor]:
        """Keep only the lower triangles (full scales), so the upper ones get no gradient."""
        if self.diagonal:
            return scale, old_scale
        if old_scale.requires_grad or not self._old_scale_lower_only:
            old_scale = torch.tril(old_scale)
        return torch.tril(scale), old_scale

    def _project_mean(
        self, loc: Tensor, old_loc: Tensor, old_scale: Tensor, diagnostics: dict[str, Tensor]
    ) -> Tensor:
        dist = self.mean_distance(loc, old_loc, old_scale)
        violated = dist > self.eps_mean
        safe = torch.where(violated, dist, torch.full_like(dist, self.eps_mean))
        shrink = torch.sqrt(self.eps_mean / safe).unsqueeze(-1)
        proj_loc = old_loc + (loc - old_loc) * shrink
        with torch.no_grad():
            after = torch.where(violated, self.mean_distance(proj_loc, old_loc, old_scale), dist)
            diagnostics["mean_dist_before"] = dist.mean()
            diagnostics["mean_dist_after"] = after.mean()
            diagnostics["frac_mean_projected"] = violated.to(dist.dtype).mean()
            diagnostics["_mean_excess"] = ((after - self.eps_mean) / self.eps_mean).max()
            if self._distance_is_kl:
                diagnostics["kl_mean_before"] = diagnostics["mean_dist_before"]
                diagnostics["kl_mean_after"] = diagnostics["mean_dist_after"]
            else:
                diagnostics["kl_mean_before"] = kl_mean(loc, old_loc, old_scale, self.diagonal).mean()
                diagnostics["kl_mean_after"] = kl_mean(
                    proj_loc, old_loc, old_scale, self.diagonal
                ).mean()
        return proj_loc

    def _project_cov(
        self, scale: Tensor, old_scale: Tensor, diagnostics: dict[str, Tensor]
    ) -> Tensor:
        event_dims = 1 if self.diagonal else 2
        batch_shape = scale.shape[: scale.ndim - event_dims]
        event_shape = scale.shape[scale.ndim - event_dims :]
        input_dtype = scale.dtype
        flat = scale.reshape(-1, *event_shape)
        old_flat = old_scale.reshape(-1, *event_shape)
        compute_dtype = self.cov_compute_dtype
        if compute_dtype is not None and torch.finfo(compute_dtype).bits > torch.finfo(input_dtype).bits:
            flat, old_flat = flat.to(compute_dtype), old_flat.to(compute_dtype)
        dist, aux = self._cov_prepare(flat, old_flat)
        dist = dist.detach()
        violated = dist > self.eps_cov
        n_violated = int(violated.sum())
        iterations = 0
        out = flat
        after = dist
        if n_violated:
            all_rows = n_violated == flat.shape[0]
            idx = None if all_rows else violated.nonzero().squeeze(-1)

            def take(x: Any) -> Any:
                if isinstance(x, tuple):
                    return tuple(take(item) for item in x)
                return x if (all_rows or x is None) else x[idx]

            proj_rows, iterations, after_rows = self._project_cov_rows(
                take(flat), take(old_flat), take(dist), take(aux)
            )
            out = proj_rows if all_rows else flat.index_copy(0, idx, proj_rows)
            with torch.no_grad():
                if after_rows is None:
                    after_rows = self.cov_distance(proj_rows, take(old_flat))
                after_rows = after_rows.detach()
                after = after_rows if all_rows else dist.index_copy(0, idx, after_rows)
        with torch.no_grad():
            diagnostics["cov_dist_before"] = dist.mean()
            diagnostics["cov_dist_after"] = after.mean()
            diagnostics["frac_cov_projected"] = violated.to(dist.dtype).mean()
            diagnostics["solver_iterations"] = torch.tensor(
                float(iterations), dtype=dist.dtype, device=dist.device
            )
            diagnostics["_cov_excess"] = ((after - self.eps_cov) / self.eps_cov).max()
            if self._distance_is_kl:
                diagnostics["kl_cov_before"] = diagnostics["cov_dist_before"]
                diagnostics["kl_cov_after"] = diagnostics["cov_dist_after"]
            else:
                diagnostics["kl_cov_before"] = kl_cov(flat, old_flat, self.diagonal).mean()
                diagnostics["kl_cov_after"] = kl_cov(out, old_flat, self.diagonal).mean()
            for key in ("cov_dist_before", "cov_dist_after", "frac_cov_projected", "solver_iterations",
                        "_cov_excess", "kl_cov_before", "kl_cov_after"):
                diagnostics[key] = diagnostics[key].to(input_dtype)
        return out.to(input_dtype).reshape(*batch_shape, *event_shape)

    @staticmethod
    def _finish_diagnostics(diagnostics: dict[str, Tensor], dtype, device) -> None:
        excess = torch.stack([diagnostics.pop("_mean_excess"), diagnostics.pop("_cov_excess")])
        diagnostics["max_violation"] = excess.max().clamp_min(0.0).to(dtype)
        for key, value in diagnostics.items():
            diagnostics[key] = value.detach()

    def _validate(
        self,
        loc: Tensor,
        scale: Tensor,
        old_loc: Tensor,
        old_scale: Tensor,
        names: tuple[str, str] = ("old_loc", "old_scale_tril"),
    ) -> None:
        tensors = {"loc": loc, "scale_tril": scale, names[0]: old_loc, names[1]: old_scale}
        for key, value in tensors.items():
            if not isinstance(value, Tensor):
                raise TypeError(f"{key} must be a torch.Tensor, got {type(value).__name__}")
            if not value.is_floating_point():
                raise TypeError(f"{key} must be a floating point tensor, got dtype {value.dtype}")
            if value.dtype != loc.dtype:
                raise TypeError(f"{key} has dtype {value.dtype} but loc has dtype {loc.dtype}")
            if value.device != loc.device:
                raise ValueError(f"{key} is on device {value.device} but loc is on {loc.device}")
        if loc.ndim < 1 or loc.shape[-1] < 1 or loc.numel() == 0:
            raise ValueError(
                f"loc must have shape [*, n] with n >= 1 and a non-empty batch, got {tuple(loc.shape)}"
            )
        n = loc.shape[-1]
        if old_loc.shape != loc.shape:
            raise ValueError(
                f"{names[0]} shape {tuple(old_loc.shape)} differs from loc shape {tuple(loc.shape)}"
            )
        event = (n,) if self.diagonal else (n, n)
        kind = "std vector [*, n] (diagonal=True)" if self.diagonal else "scale_tril [*, n, n]"
        if scale.ndim < len(event) or tuple(scale.shape[scale.ndim - len(event) :]) != event:
            raise ValueError(
                f"scale_tril must be a {kind} with n={n} matching loc, got shape {tuple(scale.shape)}"
            )
        if old_scale.shape != scale.shape:
            raise ValueError(
                f"{names[1]} shape {tuple(old_scale.shape)} differs from scale_tril shape "
                f"{tuple(scale.shape)}"
            )
        scale_batch = scale.shape[: scale.ndim - len(event)]
        try:
            broadcast = torch.broadcast_shapes(scale_batch, loc.shape[:-1])
        except RuntimeError:
            broadcast = None
        if broadcast != loc.shape[:-1]:
            raise ValueError(
                f"scale_tril batch shape {tuple(scale_batch)} does not broadcast to the loc batch "
                f"shape {tuple(loc.shape[:-1])}"
            )
        for key, value in tensors.items():
            # One reduction instead of an elementwise mask; the exact check only on suspicion
            # (a non-finite sum can also come from overflow of huge finite entries).
            if not bool(torch.isfinite(value.sum())) and not bool(torch.isfinite(value).all()):
                raise ValueError(f"{key} contains NaN or Inf")
        for key in ("scale_tril", names[1]):
            value = tensors[key]
            diag = value if self.diagonal else torch.diagonal(value, dim1=-2, dim2=-1)
            if not bool((diag > 0).all()):
                raise ValueError(
                    f"{key} must have a strictly positive diagonal (a valid Cholesky factor / std)"
                )

    def extra_repr(self) -> str:
        return (
            f"eps_mean={self.eps_mean}, eps_cov={self.eps_cov}, diagonal={self.diagonal}, "
            f"trust_region_coef={self.trust_region_coef}"
        )


class IdentityProjection(BaseProjection):
    """No projection (ablations): returns the inputs unchanged, with KL diagnostics.

    ``eps_mean`` / ``eps_cov`` are accepted and ignored so that configurations can switch the
    projection by name only; :meth:`trust_region_loss` is zero.

    Example:
        >>> proj = IdentityProjection()
        >>> res = proj(torch.zeros(2), torch.eye(2), torch.ones(2), torch.eye(2))
        >>> bool(torch.equal(res.loc, torch.zeros(2))), float(res.diagnostics["kl_mean_before"])
        (True, 1.0)
    """

    name = "none"
    _distance_is_kl = True
    _old_scale_lower_only = True

    def __init__(
        self,
        eps_mean: float | None = None,
        eps_cov: float | None = None,
        *,
        diagonal: bool = False,
        entropy_schedule: EntropySchedule | None = None,
        trust_region_coef: float = 0.0,
        validate_args: bool = True,
    ) -> None:
        super().__init__(
            1.0,
            1.0,
            diagonal=diagonal,
            entropy_schedule=entropy_schedule,
            trust_region_coef=trust_region_coef,
            validate_args=validate_args,
        )

    def cov_distance(self, scale: Tensor, old_scale: Tensor) -> Tensor:
        return kl_cov(scale, old_scale, self.diagonal)

    def forward(
        self,
        loc: Tensor,
        scale_tril: Tensor,
        old_loc: Tensor,
        old_scale_tril: Tensor,
        *,
        step: int | None = None,
        entropy_bound: float | Tensor | None = None,
    ) -> ProjectionResult:
        if self.validate_args:
            self._validate(loc, scale_tril, old_loc, old_scale_tril)
        scale_tril, old_scale_tril = self._lower(scale_tril, old_scale_tril)
        with torch.no_grad():
            kl_m = kl_mean(loc, old_loc, old_scale_tril, self.diagonal).mean()
            kl_c = kl_cov(scale_tril, old_scale_tril, self.diagonal).mean()
        zero = torch.zeros((), dtype=loc.dtype, device=loc.device)
        diagnostics = {
            "kl_mean_before": kl_m,
            "kl_mean_after": kl_m,
            "kl_cov_before": kl_c,
            "kl_cov_after": kl_c,
            "mean_dist_before": kl_m,
            "mean_dist_after": kl_m,
            "cov_dist_before": kl_c,
            "cov_dist_after": kl_c,
            "frac_mean_projected": zero,
            "frac_cov_projected": zero,
            "solver_iterations": zero,
            "max_violation": zero,
        }
        scale_tril = self._entropy_control(scale_tril, step, entropy_bound, diagnostics, loc)
        return ProjectionResult(loc, scale_tril, diagnostics)

    def trust_region_loss(
        self, loc: Tensor, scale_tril: Tensor, proj_loc: Tensor, proj_scale_tril: Tensor
    ) -> Tensor:
        return torch.zeros((), dtype=loc.dtype, device=loc.device)
