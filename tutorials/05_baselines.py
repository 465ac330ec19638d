# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 5. Baselines from the same pieces: BBRL and SAC over MP parameters
#
# The paper compares TCE with black-box episodic RL (BBRL) and with an off-policy learner over
# the same movement primitives. Both are built here from the pieces TCE uses, in a plain
# TorchRL loop:
#
# | method | likelihood | advantage / critic | update |
# |---|---|---|---|
# | BBRL | the sampled MP parameters, one per episode | `R - V(context)` (TorchRL's `TD0Estimator`) | trust-region projection, `BBRLLoss` |
# | SAC over MP parameters | TanhNormal over the MP parameters | `Q(context, w)` on the return | TorchRL's `SACLoss`, replay buffer |
#
# The task is the 2-D point mass of tutorial 2 (the context is the goal).

# %%
import os

import matplotlib.pyplot as plt
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import MLP

from torchrl_tce.envs import drop_reset_copies, make_env
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import BBRLLoss
from torchrl_tce.projections import make_projection
from torchrl_tce.trainers import load_config, make_sac_mp
from torchrl_tce.trainers.builder_sac import TRANSITION_KEYS

plt.rcParams["figure.dpi"] = 64  # small figures keep the committed notebooks small

FAST = os.environ.get("TCE_TUTORIAL_FAST") == "1"  # the test suite runs a short version
ITERATIONS, EPISODES = (3, 16) if FAST else (20, 32)
torch.manual_seed(0)

env = make_env("toy/point_mass", seed=0)
T, D = env.task.max_episode_steps, env.task.num_dof
context_dim = env.observation_spec["observation"].shape[-1]
prodmp = ProDMP(num_dof=D, num_basis=3, tau=1.0, dt=env.task.dt)


@torch.no_grad()
def evaluate(policy, episodes=16, seed=123):
    """Mean deterministic return on the same goals."""
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        return sum(float(env.rollout(1, policy)["next", "reward"].sum()) for _ in range(episodes)) / episodes


# %% [markdown]
# ## BBRL: one decision per episode
#
# The policy is TCE's (context -> full-covariance Gaussian over the ProDMP weights -> desired
# trajectory); the critic reads only the context. `BBRLLoss` scores the sampled parameters
# `mp_params` under the projected policy; its default value estimator is TorchRL's
# `TD0Estimator` with the episode's `done` read as terminal, so the advantage is the return
# minus `V(context)`. With `set_variance=True` (the official BBRL setting) the shared
# covariance is set to the projected one after each step.

# %%
def bbrl(diagonal: bool):
    torch.manual_seed(0)
    net = GaussianMPPolicyNet(context_dim, prodmp.num_params, hidden=[32, 32], init_std=0.2,
                              diagonal_cov=diagonal)
    actor, policy = make_mp_actor(net, prodmp, T)
    critic = TensorDictModule(MLP(in_features=context_dim, out_features=1, num_cells=[32, 32]),
                              in_keys=["observation"], out_keys=["state_value"])
    projection = make_projection("kl", eps_mean=0.5, eps_cov=0.05, trust_region_coef=10.0,
                                 diagonal=diagonal)
    loss = BBRLLoss(actor, critic, projection, set_variance=True)
    return net, policy, critic, loss


net, policy, critic, loss = bbrl(diagonal=False)
policy_opt = torch.optim.Adam(net.parameters(), lr=3e-3)
critic_opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
collector = Collector(make_env("toy/point_mass", seed=1), policy, frames_per_batch=EPISODES,
                      total_frames=ITERATIONS * EPISODES, postproc=drop_reset_copies(), auto_register_policy_transforms=False)
returns = {"BBRL cov": [evaluate(policy)]}
for batch in collector:
    loss.value_estimator(batch)                  # advantage = R - V(context), value_target = R
    for _ in range(10):                          # critic epochs
        critic_opt.zero_grad()
        loss.critic_loss(batch)["loss_critic"].backward()
        critic_opt.step()
    inputs = loss.actor_inputs(batch)            # parameters, old log-densities, advantages
    for _ in range(20):                          # policy epochs
        out = loss.actor_loss(inputs)
        policy_opt.zero_grad()
        (out["loss_objective"] + out["loss_trust_region"]).backward()
        policy_opt.step()
        net.set_shared_scale_tril(loss.projected_scale_tril(inputs))   # set_variance
    collector.update_policy_weights_()
    returns["BBRL cov"].append(evaluate(policy))
collector.shutdown()
print("BBRL cov, deterministic return:", [round(r, 1) for r in returns["BBRL cov"]])

# %% [markdown]
# ## BBRL std: a diagonal covariance
#
# `diagonal_cov=True` gives one std per parameter and `diagonal=True` a projection acting on
# the standard deviations: the covariance stays exactly diagonal (a full factor handed to a
# diagonal projection is an error). The loop is the same; one iteration shows it.

# %%
net_std, policy_std, critic_std, loss_std = bbrl(diagonal=True)
batch = Collector(make_env("toy/point_mass", seed=2), policy_std, frames_per_batch=EPISODES,
                  total_frames=EPISODES, postproc=drop_reset_copies(),
                  auto_register_policy_transforms=False).next()
loss_std.value_estimator(batch)
inputs = loss_std.actor_inputs(batch)
opt = torch.optim.Adam(net_std.parameters(), lr=3e-3)
for _ in range(20):
    out = loss_std.actor_loss(inputs)
    opt.zero_grad()
    (out["loss_objective"] + out["loss_trust_region"]).backward()
    opt.step()
    net_std.set_shared_scale_tril(loss_std.projected_scale_tril(inputs))
factor = net_std.shared_scale_tril().detach()
off_diagonal = factor - torch.diag_embed(factor.diagonal())
assert torch.count_nonzero(off_diagonal) == 0
print("stds after one BBRL std update:", factor.diagonal().numpy().round(3))

# %% [markdown]
# ## SAC over MP parameters
#
# `make_sac_mp(cfg)` builds a TanhNormal actor over the MP parameters, two Q-networks on
# `(context, mp_params)` and TorchRL's `SACLoss`, whose keys make every episode one terminal
# transition (the Q target is the scaled return). Each collected episode goes into a TorchRL
# replay buffer as `(context, w, R)`; gradient steps sample from it.

# %%
cfg = load_config("../configs/sac_mp_point_mass.yaml")
sac = make_sac_mp(cfg, env=env)
buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(10_000), batch_size=cfg.sac.batch_size)
params = lambda module: list(module.flatten_keys().values())  # noqa: E731
optimizers = [torch.optim.Adam(params(sac.loss.actor_network_params), lr=cfg.policy.lr),
              torch.optim.Adam(params(sac.loss.qvalue_network_params), lr=cfg.critic.lr),
              torch.optim.Adam([sac.loss.log_alpha], lr=cfg.sac.alpha_lr)]
collector = Collector(make_env("toy/point_mass", seed=3), sac.policy, frames_per_batch=EPISODES,
                      total_frames=ITERATIONS * EPISODES, postproc=drop_reset_copies(), auto_register_policy_transforms=False)
returns["SAC over MP parameters"] = [evaluate(sac.policy)]
torch.set_num_threads(1)  # small networks: one thread is fastest
for batch in collector:
    transitions = batch.reshape(-1).select(*TRANSITION_KEYS)
    transitions["next", "reward"] = transitions["next", "reward"] * cfg.sac.reward_scale
    buffer.extend(transitions)
    for _ in range(4 * EPISODES):
        out = sac.loss(buffer.sample())
        for opt in optimizers:
            opt.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        for opt in optimizers:
            opt.step()
        sac.target_updater.step()
    returns["SAC over MP parameters"].append(evaluate(sac.policy))
collector.shutdown()
print("SAC, deterministic return:", [round(r, 1) for r in returns["SAC over MP parameters"]])

# %%
fig, ax = plt.subplots(figsize=(6, 3.5))
for name, values in returns.items():
    ax.plot([i * EPISODES * T for i in range(len(values))], values, marker="o", label=name)
ax.set_xlabel("env steps")
ax.set_ylabel("deterministic return (16 goals)")
ax.legend()
plt.show()
assert all(torch.isfinite(torch.tensor(v)).all() for v in returns.values())

# %% [markdown]
# The same methods run from a config with the trainer: `algorithm: bbrl` (`policy.diagonal_cov`
# for BBRL std) or `algorithm: sac_mp`, e.g.
# `python -m torchrl_tce.train --config configs/bbrl_cov_point_mass.yaml` (docs/design.md §10).
