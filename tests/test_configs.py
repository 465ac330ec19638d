"""Every shipped config loads, is named after its file, and builds its components."""

from __future__ import annotations

from pathlib import Path

import pytest

from torchrl_tce.trainers import load_config, make_components, make_sac_mp
from torchrl_tce.trainers.builder import num_iterations

CONFIGS = sorted((Path(__file__).resolve().parents[1] / "configs").glob("*.yaml"))


def test_there_are_configs_for_every_algorithm():
    algorithms = {load_config(path).algorithm for path in CONFIGS}
    assert algorithms == {"tce", "bbrl", "sac_mp"}


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_config_builds(path):
    cfg = load_config(path)
    assert cfg.experiment == path.stem
    build = make_sac_mp if cfg.algorithm == "sac_mp" else make_components
    parts = build(cfg)
    assert num_iterations(cfg, parts.info) >= 1
    if cfg.algorithm != "sac_mp":
        assert parts.loss.projection.diagonal == cfg.policy.diagonal_cov
        assert parts.policy_net.diagonal_cov == cfg.policy.diagonal_cov
