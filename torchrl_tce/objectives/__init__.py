"""Loss modules."""

from torchrl_tce.objectives.tce import ActorInputs, TCELoss

__all__ = ["ActorInputs", "TCELoss"]
