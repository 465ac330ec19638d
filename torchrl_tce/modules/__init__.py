"""Neural and movement-primitive modules."""

from torchrl_tce.modules.prodmp import ExpDecayPhase, LinearMap, ProDMP, ProDMPModule

__all__ = ["ExpDecayPhase", "LinearMap", "ProDMP", "ProDMPModule"]
