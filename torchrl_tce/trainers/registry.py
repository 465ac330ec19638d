"""The trainer of each ``cfg.algorithm``."""

from __future__ import annotations

from torchrl_tce.trainers.base import Trainer
from torchrl_tce.trainers.config import RunConfig
from torchrl_tce.trainers.sac_mp import SACMPTrainer
from torchrl_tce.trainers.tce import TCETrainer

#: algorithm -> trainer class (TCE and BBRL share the on-policy episodic loop)
TRAINERS: dict[str, type[Trainer]] = {"tce": TCETrainer, "bbrl": TCETrainer, "sac_mp": SACMPTrainer}


def make_trainer(cfg: RunConfig) -> Trainer:
    """The trainer of ``cfg.algorithm``, built from ``cfg``."""
    if cfg.algorithm not in TRAINERS:
        raise ValueError(f"config field 'algorithm': unknown {cfg.algorithm!r}; one of {sorted(TRAINERS)}")
    return TRAINERS[cfg.algorithm](cfg)
