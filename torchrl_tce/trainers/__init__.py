"""Training loops, their configuration, and the builders of a run's components."""

from torchrl_tce.trainers.base import Trainer
from torchrl_tce.trainers.builder import (
    EpisodicComponents,
    TaskInfo,
    TCEComponents,
    make_tce,
    task_info,
)
from torchrl_tce.trainers.builder_bbrl import BBRLComponents, make_bbrl
from torchrl_tce.trainers.builder_sac import SACMPComponents, make_sac_mp
from torchrl_tce.trainers.components import make_components
from torchrl_tce.trainers.config import ConfigError, RunConfig, load_config
from torchrl_tce.trainers.registry import TRAINERS, make_trainer
from torchrl_tce.trainers.sac_mp import SACMPTrainer
from torchrl_tce.trainers.tce import TCETrainer

__all__ = ["BBRLComponents", "ConfigError", "EpisodicComponents", "RunConfig", "SACMPComponents",
           "SACMPTrainer", "TCEComponents", "TCETrainer", "TRAINERS", "TaskInfo", "Trainer",
           "load_config", "make_bbrl", "make_components", "make_sac_mp", "make_tce",
           "make_trainer", "task_info"]
