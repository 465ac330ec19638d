"""Build a projection layer by name (``"kl"``, ``"frobenius"``, ``"w2"``, ``"none"``)."""

from __future__ import annotations

from typing import Any

from torchrl_tce.projections.base import BaseProjection, IdentityProjection
from torchrl_tce.projections.frobenius import FrobeniusProjection
from torchrl_tce.projections.kl import KLProjection
from torchrl_tce.projections.wasserstein import W2Projection

__all__ = ["PROJECTIONS", "make_projection"]

PROJECTIONS: dict[str, type[BaseProjection]] = {
    "kl": KLProjection,
    "frobenius": FrobeniusProjection,
    "w2": W2Projection,
    "none": IdentityProjection,
}


def make_projection(name: str, **kwargs: Any) -> BaseProjection:
    """Instantiate the projection registered under ``name`` with ``kwargs``.

    Args:
        name: one of ``"kl"``, ``"frobenius"``, ``"w2"``, ``"none"`` (case-insensitive).
        **kwargs: constructor arguments, e.g. ``eps_mean``, ``eps_cov``, ``diagonal``.

    Example:
        >>> proj = make_projection("kl", eps_mean=0.05, eps_cov=5e-4)
        >>> type(proj).__name__, proj.eps_cov
        ('KLProjection', 0.0005)
    """
    if not isinstance(name, str) or name.lower() not in PROJECTIONS:
        raise ValueError(f"unknown projection {name!r}; choose one of {sorted(PROJECTIONS)}")
    return PROJECTIONS[name.lower()](**kwargs)
