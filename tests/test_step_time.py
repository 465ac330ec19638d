"""The step critic's time input (AppendStepTime, critic.step_time)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_tce.modules.step_time import AppendStepTime
from torchrl_tce.trainers import ConfigError, load_config, make_tce
from torchrl_tce.trainers.config import step_time_rule


def test_appended_feature_is_the_state_time():
    states = torch.randn(3, 2, 6, 4, dtype=torch.float64)
    out = AppendStepTime(dt=0.008)(states)
    assert out.shape == (3, 2, 6, 5)
    torch.testing.assert_close(out[..., :4], states)
    expected = torch.tensor([0, 1, 2, 3, 4, 5], dtype=torch.float64) * 0.008
    for index in range(3):
        torch.testing.assert_close(out[index, 1, :, -1], expected)
    with pytest.raises(ValueError, match="sequence"):
        AppendStepTime(0.1)(torch.zeros(4))
    with pytest.raises(ValueError, match="dt"):
        AppendStepTime(0.0)


def fitted_error(step_time: bool, tmp_path) -> float:
    """Relative squared error of the TCE step critic fitted to the return-to-go of a task that
    pays -1 per step from states that never change: only the time tells the values apart."""
    torch.manual_seed(0)
    cfg = load_config("configs/tce_point_mass.yaml",
                      [f"log.out_dir={tmp_path}", f"critic.step_time={str(step_time).lower()}"])
    tce = make_tce(cfg)
    n, steps = 8, tce.info.num_steps
    states = torch.zeros(n, steps + 1, tce.info.state_dim)
    batch = TensorDict({("next", "step_obs"): states,
                        ("next", "step", "valid"): torch.ones(n, steps, dtype=torch.bool)}, [n])
    tce.update_obs_norm(batch)
    target = -(steps - torch.arange(steps + 1, dtype=torch.float32)).expand(n, -1)[..., None]
    optim = torch.optim.Adam(tce.critic.parameters(), lr=1e-2)
    for _ in range(400):
        value = tce.critic(batch.select(("next", "step_obs")))["next", "step_value"]
        loss = ((value - target) ** 2).mean()
        optim.zero_grad()
        loss.backward()
        optim.step()
    return float(loss.detach() / target.var())


def test_the_time_input_lets_the_critic_fit_a_time_dependent_value(tmp_path):
    assert fitted_error(True, tmp_path) < 0.02
    assert fitted_error(False, tmp_path) > 0.9  # a constant is all it can fit


def test_step_time_defaults_and_errors(tmp_path):
    out = f"log.out_dir={tmp_path}"
    assert step_time_rule(load_config("configs/tce_point_mass.yaml", [out]))
    assert not step_time_rule(load_config("configs/tce_point_mass.yaml", [out, "critic.step_time=false"]))
    assert not step_time_rule(load_config("configs/bbrl_cov_point_mass.yaml", [out]))
    with pytest.raises(ConfigError, match=r"critic\.step_time"):
        load_config("configs/bbrl_cov_point_mass.yaml", [out, "critic.step_time=true"])
    tce = make_tce(load_config("configs/tce_point_mass.yaml", [out]))
    first = next(m for m in tce.critic_mlp.modules() if isinstance(m, torch.nn.Linear))
    assert first.in_features == tce.info.state_dim + 1 == tce.obs_norm.mean.shape[0]
