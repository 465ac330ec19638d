"""The episodic components of a run, by ``cfg.algorithm``."""

from __future__ import annotations

import torch
from torchrl.envs import EnvBase

from torchrl_tce.trainers.builder import EpisodicComponents, make_tce
from torchrl_tce.trainers.builder_bbrl import make_bbrl
from torchrl_tce.trainers.config import RunConfig

BUILDERS = {"tce": make_tce, "bbrl": make_bbrl}


def make_components(cfg: RunConfig, env: EnvBase | None = None,
                    device: str | torch.device | None = None) -> EpisodicComponents:
    """:func:`~torchrl_tce.trainers.make_tce` or :func:`~torchrl_tce.trainers.make_bbrl`."""
    if cfg.algorithm not in BUILDERS:
        raise ValueError(f"config field 'algorithm': unknown {cfg.algorithm!r}; one of {sorted(BUILDERS)}")
    return BUILDERS[cfg.algorithm](cfg, env=env, device=device)
