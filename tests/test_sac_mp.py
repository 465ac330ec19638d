"""SAC over MP parameters: TorchRL's SACLoss on one-decision episodes, the replay buffer across
checkpoints, and learning the point mass."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tests.checkpoints import assert_same_state
from tests.learning import assert_learns
from torchrl_tce.envs import make_env
from torchrl_tce.trainers import SACTrainer, load_config, make_sac_mp, make_trainer
from torchrl_tce.trainers.builder_sac import TRANSITION_KEYS

SAC_POINT_MASS = "configs/sac_mp_point_mass.yaml"


def config(tmp_path, *overrides):
    return load_config(SAC_POINT_MASS, [f"log.out_dir={tmp_path}", "log.progress_bar=false", *overrides])


def test_the_q_target_is_the_return_even_at_a_time_limit():
    """Q(c, w) = const: the Q loss is sum over the Q-nets of (const - R)^2 for episodes that hit
    their time limit (terminated False), i.e. no bootstrap from the next context."""
    sac = make_sac_mp(load_config(SAC_POINT_MASS))
    env = make_env("toy/point_mass", seed=0)
    td = torch.cat([env.rollout(1, sac.policy) for _ in range(6)]).reshape(-1).select(*TRANSITION_KEYS)
    assert not bool(td["next", "terminated"].any()) and bool(td["next", "done"].all())
    with torch.no_grad():
        for params in (sac.loss.qvalue_network_params, sac.loss.target_qvalue_network_params):
            for key, value in params.items(True, True):
                value.zero_()
                if key[-1] == "bias" and value.shape[-1] == 1:
                    value.fill_(-3.0)
    out = sac.loss(td)
    reward = td["next", "reward"].squeeze(-1)
    expected = sac.loss.num_qvalue_nets * ((-3.0 - reward) ** 2).mean()
    assert float(out["loss_qvalue"].detach()) == pytest.approx(float(expected), rel=1e-5)


def test_mp_parameters_stay_inside_the_action_bound():
    sac = make_sac_mp(load_config(SAC_POINT_MASS, ["sac.action_bound=0.3"]))
    env = make_env("toy/point_mass", seed=0)
    with torch.no_grad():
        for p in sac.actor.parameters():
            p.add_(torch.randn_like(p))
    params = torch.cat([env.rollout(1, sac.policy)["mp_params"] for _ in range(20)])
    assert float(params.detach().abs().max()) <= 0.3 and float(params.detach().abs().max()) > 0.2
    # the deterministic parameters are 0.3 tanh(loc), and the trajectory tracked is the ProDMP's
    # of those parameters at the control times t0 + (k + 1) dt
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.rollout(1, sac.policy)  # one episode: batch [1]
    torch.testing.assert_close(td["mp_params"], 0.3 * torch.tanh(td["loc"]), rtol=1e-5, atol=1e-6)
    steps = td["action", "pos"].shape[-2]
    times = td["init_time"][:, None] + sac.prodmp.dt * torch.arange(1, steps + 1, dtype=td["init_time"].dtype)
    pos, vel = sac.prodmp.trajectory(td["mp_params"], td["init_time"], td["init_pos"], td["init_vel"], times)
    torch.testing.assert_close(td["action", "pos"], pos)
    torch.testing.assert_close(td["action", "vel"], vel)


def test_trainer_by_algorithm_and_resume_keeps_the_buffer(tmp_path):
    """A run stopped after 2 of 3 iterations resumes with its networks, optimisers and replay
    buffer as saved, and adds the third iteration's episodes to that buffer."""
    steps = ["train.total_env_steps=4800", "train.episodes_per_iter=32", "sac.learning_starts=32",
             "sac.updates_per_iter=8", "sac.batch_size=16", "eval.every_iters=0",
             "eval.final_episodes=0", "log.checkpoint_every_iters=1"]
    part = make_trainer(config(tmp_path, *steps))
    assert isinstance(part, SACTrainer)
    part.num_iters = 2
    part.train()
    saved_buffer = part.buffer[:].clone()
    # the buffer holds each iteration's 32 episodes in order, their rewards scaled by sac.reward_scale
    assert part.cfg.sac.reward_scale == 0.1
    for k in range(2):
        stored = saved_buffer[32 * k:32 * (k + 1)]["next", "reward"].double().mean()
        assert float(stored) == pytest.approx(0.1 * part.history[k]["train_return"], rel=1e-5)
    saved_loss = {k: v.clone() for k, v in part.loss.state_dict().items()}
    resumed = SACTrainer(config(tmp_path, *steps, "resume=true"))
    assert resumed.iteration == 2 and len(resumed.buffer) == 64
    assert (resumed.buffer[:] == saved_buffer).all()
    assert_same_state(saved_loss, dict(resumed.loss.state_dict()), "loss")
    for name in ("actor_opt", "qvalue_opt", "alpha_opt"):  # Adam's moments and step counts
        saved = getattr(part, name).state_dict()
        assert len(saved["state"]) > 0, name
        assert_same_state(saved, getattr(resumed, name).state_dict(), name)
    resumed.train()
    assert len(resumed.buffer) == 96 and (resumed.buffer[:64] == saved_buffer).all()
    assert [r["iteration"] for r in resumed.history] == [1, 2, 3]
    assert resumed.history[-1]["loss_qvalue"] is not None
    actor_keys = [k for k in saved_loss if k.startswith("actor_network_params")]
    assert any(not torch.equal(resumed.loss.state_dict()[k], saved_loss[k]) for k in actor_keys)


def test_bad_sac_config_names_the_field():
    from torchrl_tce.trainers import ConfigError

    with pytest.raises(ConfigError, match="sac.action_bound"):
        load_config(SAC_POINT_MASS, ["sac.action_bound=0"])
    with pytest.raises(ConfigError, match="sac.tau"):
        load_config(SAC_POINT_MASS, ["sac.tau=1.5"])


@pytest.mark.slow
def test_sac_mp_learns_point_mass(tmp_path):
    """Deterministic return on the same goals before and after the config's 32k steps."""
    trainer = SACTrainer(config(tmp_path, "eval.every_iters=0", "eval.final_episodes=0", "seed=3"))
    assert_learns(trainer, margin=4.0)
