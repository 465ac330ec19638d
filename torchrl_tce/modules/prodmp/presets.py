"""ProDMP settings of the reference tasks (docs/design.md §8), as keyword arguments of :class:`ProDMP`.

Example:
    >>> from torchrl_tce.modules import ProDMP
    >>> ProDMP(**PRODMP_PRESETS["box_pushing"]).num_params
    63
"""

from __future__ import annotations

from types import MappingProxyType

PRODMP_PRESETS = MappingProxyType({
    "box_pushing": MappingProxyType(dict(
        num_dof=7, num_basis=8, tau=2.0, delay=0.0, alpha_phase=3.0, alpha=10.0,
        basis_bandwidth_factor=3.0, weights_scale=0.3, goal_scale=0.3, auto_scale_basis=True,
        relative_goal=False, dt=0.02)),
    "metaworld": MappingProxyType(dict(
        num_dof=4, num_basis=8, tau=5.0, delay=0.0, alpha_phase=3.0, alpha=10.0,
        basis_bandwidth_factor=5.0, weights_scale=0.1, goal_scale=0.1, auto_scale_basis=True,
        relative_goal=True, dt=0.0125)),
    "table_tennis": MappingProxyType(dict(
        num_dof=7, num_basis=3, tau=0.75, delay=0.3, alpha_phase=3.0, alpha=25.0,
        basis_bandwidth_factor=3.0, weights_scale=0.7, goal_scale=0.1, auto_scale_basis=True,
        relative_goal=True, dt=0.008)),
    "hopper_jump": MappingProxyType(dict(
        num_dof=3, num_basis=3, tau=0.8, delay=0.0, alpha_phase=3.0, alpha=10.0,
        basis_bandwidth_factor=3.0, weights_scale=1.0, goal_scale=1.0, auto_scale_basis=True,
        relative_goal=False, dt=0.008)),
})
