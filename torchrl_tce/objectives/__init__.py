"""Loss modules."""

from torchrl_tce.objectives.tce import TCELoss

__all__ = ["TCELoss"]
