"""Training loops, their configuration, and the builder of a run's TCE components."""

from torchrl_tce.trainers.builder import TaskInfo, TCEComponents, make_tce, task_info
from torchrl_tce.trainers.config import ConfigError, RunConfig, load_config
from torchrl_tce.trainers.tce import TCETrainer

__all__ = ["ConfigError", "RunConfig", "TCEComponents", "TCETrainer", "TaskInfo", "load_config",
           "make_tce", "task_info"]
