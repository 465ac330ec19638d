"""Training loops and their configuration."""

from torchrl_tce.trainers.config import ConfigError, RunConfig, load_config
from torchrl_tce.trainers.tce import TCETrainer

__all__ = ["ConfigError", "RunConfig", "TCETrainer", "load_config"]
