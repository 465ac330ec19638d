"""ProDMP: phase, basis and primitive, plus its TensorDict module face."""

from torchrl_tce.modules.prodmp.basis import NormalizedRBFBasis, ProDMPBasis, cumulative_trapezoid
from torchrl_tce.modules.prodmp.phase import ExpDecayPhase
from torchrl_tce.modules.prodmp.presets import PRODMP_PRESETS
from torchrl_tce.modules.prodmp.primitive import REG_SCOPES, LinearMap, ProDMP, SegmentBasis
from torchrl_tce.modules.prodmp.tensordict_module import ProDMPModule

__all__ = [
    "ExpDecayPhase",
    "LinearMap",
    "NormalizedRBFBasis",
    "PRODMP_PRESETS",
    "REG_SCOPES",
    "ProDMP",
    "ProDMPBasis",
    "ProDMPModule",
    "SegmentBasis",
    "cumulative_trapezoid",
]
