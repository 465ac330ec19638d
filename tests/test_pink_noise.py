"""Power-law (pink) action noise: its spectrum and variance, and the exploration module's
per-episode sequences."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import TanhNormal

from torchrl_tce.modules.pink_noise import PinkNoiseModule, powerlaw_noise


def spectral_slope(x: torch.Tensor) -> float:
    """Least-squares slope of log power against log frequency (non-zero, sub-Nyquist bins),
    the power averaged over the leading dims."""
    steps = x.shape[-1]
    power = torch.fft.rfft(x.double(), dim=-1).abs().pow(2).reshape(-1, steps // 2 + 1).mean(0)
    freqs = torch.arange(power.shape[0], dtype=torch.float64) / steps
    keep = slice(1, power.shape[0] - 1)
    lx, ly = freqs[keep].log(), power[keep].log()
    lx = lx - lx.mean()
    return float((lx * (ly - ly.mean())).sum() / (lx * lx).sum())


@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0])
def test_powerlaw_noise_has_the_spectrum_and_unit_variance(beta):
    x = powerlaw_noise((3000,), 256, beta, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert abs(spectral_slope(x) + beta) < 0.08
    per_step = x.var(0)  # over draws, at every step
    assert abs(float(per_step.mean()) - 1.0) < 0.03
    assert float((per_step - 1.0).abs().max()) < 0.2


def test_powerlaw_noise_odd_length_and_bad_input():
    x = powerlaw_noise((4000,), 101, 1.0, generator=torch.Generator().manual_seed(1))
    assert x.shape == (4000, 101)
    assert abs(float(x.var(0).mean()) - 1.0) < 0.05
    with pytest.raises(ValueError, match="steps"):
        powerlaw_noise((2,), 1)
    with pytest.raises(ValueError, match="beta"):
        powerlaw_noise((2,), 10, beta=float("nan"))


def run_episodes(module: PinkNoiseModule, episodes: int, length: int, batch: int = 2) -> torch.Tensor:
    """Actions ``[episodes, batch, length, dim]`` of a zero-mean unit-scale policy."""
    dim = module.action_dim
    out = torch.empty(episodes, batch, length, dim)
    with set_exploration_type(ExplorationType.RANDOM):
        for e in range(episodes):
            for t in range(length):
                td = TensorDict({"loc": torch.zeros(batch, dim), "scale": torch.ones(batch, dim),
                                 "is_init": torch.full((batch, 1), t == 0)}, [batch])
                out[e, :, t] = module(td)["action"]
    return out


def test_pink_module_plays_one_sequence_per_episode():
    torch.manual_seed(0)
    module = PinkNoiseModule(action_dim=2, horizon=64)
    actions = run_episodes(module, episodes=150, length=64)
    within = actions.permute(0, 1, 3, 2).reshape(-1, 64)  # one row per episode, env and dim
    assert abs(spectral_slope(within) + 1.0) < 0.15
    assert abs(float(within.var(0).mean()) - 1.0) < 0.1
    # consecutive steps of an episode are strongly correlated; the first step of an episode
    # is independent of the last step of the one before
    lag1 = torch.corrcoef(torch.stack([within[:, :-1].reshape(-1), within[:, 1:].reshape(-1)]))[0, 1]
    last = actions[:-1, :, -1].reshape(-1)
    first = actions[1:, :, 0].reshape(-1)
    across = torch.corrcoef(torch.stack([last, first]))[0, 1]
    assert lag1 > 0.5
    assert abs(float(across)) < 0.15


def test_pink_module_restarts_a_single_env_and_continues_past_the_horizon():
    torch.manual_seed(1)
    module = PinkNoiseModule(action_dim=1, horizon=8)
    with set_exploration_type(ExplorationType.RANDOM):
        def step(init):
            td = TensorDict({"loc": torch.zeros(2, 1), "scale": torch.ones(2, 1),
                             "is_init": torch.tensor(init).reshape(2, 1)}, [2])
            return module(td)["action"][:, 0]

        first = step([True, True])
        sequence = module._noise.clone()
        rest = torch.stack([step([False, False]) for _ in range(3)])
        restarted = step([False, True])
    assert torch.equal(torch.cat([first[None], rest]), sequence[:, :4, 0].T)
    assert restarted[0] == sequence[0, 4, 0]  # env 0 goes on with its sequence
    assert restarted[1] == module._noise[1, 0, 0] and restarted[1] != sequence[1, 4, 0]
    restarted_sequence = module._noise[1].clone()
    with set_exploration_type(ExplorationType.RANDOM):
        tail = torch.stack([step([False, False]) for _ in range(3)])
        beyond = step([False, False])
    assert torch.equal(tail[:, 0], sequence[0, 5:8, 0])  # env 0 plays its sequence to the end
    assert torch.equal(tail[:, 1], restarted_sequence[1:4, 0])
    # env 0 is past the horizon: it starts a fresh sequence; env 1 goes on with its own
    assert beyond[0] == module._noise[0, 0, 0] and not torch.equal(module._noise[0], sequence[0])
    assert beyond[1] == restarted_sequence[4, 0] and torch.equal(module._noise[1], restarted_sequence)


def test_pink_module_squash_is_tanh_normals_and_deterministic_mode_is_left_alone():
    low, high = torch.tensor([-1.0, -2.0]), torch.tensor([1.0, 0.5])
    module = PinkNoiseModule(action_dim=2, horizon=16, low=low, high=high)
    loc = torch.tensor([[0.3, -1.2], [2.0, 0.1]])
    expected = TanhNormal(loc, torch.full_like(loc, 0.1), low=low, high=high).deterministic_sample
    torch.testing.assert_close(module.squash(loc), expected)
    td = TensorDict({"loc": loc, "scale": torch.ones(2, 2), "action": torch.zeros(2, 2),
                     "is_init": torch.ones(2, 1, dtype=torch.bool)}, [2])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert torch.equal(module(td.clone())["action"], torch.zeros(2, 2))
    with set_exploration_type(ExplorationType.RANDOM):
        action = module(td.clone())["action"]
    assert bool(((action >= low) & (action <= high)).all()) and not torch.equal(action, torch.zeros(2, 2))


def test_pink_module_errors():
    module = PinkNoiseModule(action_dim=2, horizon=16)
    td = TensorDict({"loc": torch.zeros(2), "scale": torch.ones(2)}, [])
    with set_exploration_type(ExplorationType.RANDOM), pytest.raises(KeyError, match="InitTracker"):
        module(td)
    with pytest.raises(ValueError, match="low and high"):
        PinkNoiseModule(action_dim=2, horizon=16, low=-1.0)
    with pytest.raises(ValueError, match="action_dim"):
        PinkNoiseModule(action_dim=0, horizon=16)
    with pytest.raises(ValueError, match="steps"):
        PinkNoiseModule(action_dim=1, horizon=1)
    assert math.isfinite(module.beta)


def test_building_the_module_leaves_torchs_random_state_alone():
    """SAC and PINK runs of one seed build the same networks: the module draws nothing."""
    torch.manual_seed(3)
    before = torch.get_rng_state()
    PinkNoiseModule(4, 500, 1.0)
    assert torch.equal(torch.get_rng_state(), before)
    with pytest.raises(ValueError, match="steps"):
        PinkNoiseModule(4, 1, 1.0)
    with pytest.raises(ValueError, match="beta"):
        PinkNoiseModule(4, 10, -1.0)
