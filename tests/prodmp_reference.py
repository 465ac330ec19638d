"""Builds the mp_pytorch 0.1.4 ProDMP with the same settings, as an independent oracle."""

from __future__ import annotations

import torch


def make_reference(config: dict, dtype=torch.float64):
    from mp_pytorch.basis_gn import ProDMPBasisGenerator
    from mp_pytorch.mp import ProDMP as ReferenceProDMP
    from mp_pytorch.phase_gn import ExpDecayPhaseGenerator

    phase = ExpDecayPhaseGenerator(
        tau=config["tau"], delay=config.get("delay", 0.0), alpha_phase=config.get("alpha_phase", 3.0),
        learn_tau=config.get("learn_tau", False), learn_delay=config.get("learn_delay", False),
        dtype=dtype,
    )
    basis = ProDMPBasisGenerator(
        phase_generator=phase,
        num_basis=config["num_basis"],
        basis_bandwidth_factor=config.get("basis_bandwidth_factor", 3.0),
        num_basis_outside=config.get("num_basis_outside", 0),
        dt=config["dt"],
        alpha=config.get("alpha", 25.0),
        pre_compute_length_factor=config.get("precompute_length", 6),
        dtype=dtype,
    )
    return ReferenceProDMP(
        basis_gn=basis,
        num_dof=config["num_dof"],
        weights_scale=config.get("weights_scale", 1.0),
        goal_scale=config.get("goal_scale", 1.0),
        auto_scale_basis=config.get("auto_scale_basis", False),
        relative_goal=config.get("relative_goal", False),
        disable_goal=config.get("disable_goal", False),
        dtype=dtype,
    )
