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
# # 2. A TCE pipeline from TorchRL components
#
# Every piece of TCE is a TorchRL component, so a training loop is the familiar one:
#
# | piece | TorchRL role |
# |---|---|
# | `make_env(...)`: one env step = one whole episode, tracked by the task's controller | `EnvBase` |
# | `make_mp_actor(...)`: context -> Gaussian over ProDMP weights -> desired trajectory | `ProbabilisticActor` + `TensorDictModule` |
# | `SegmentSampler`: which pairs of trajectory times the update scores | `Transform` (batch, replay buffer or env) |
# | `SegmentAdvantage`: step critic targets and per-segment advantages | value estimator |
# | `TCELoss`: projected, importance-weighted segment likelihoods + critic loss | `LossModule` |
#
# Below: a 2-D point mass that must reach a goal (the context), collected by a
# `MultiSyncCollector` with two worker processes, minibatches from a replay buffer, and
# `loss(td)` as with any TorchRL loss.
#
# Run it in Jupyter, or from the command line with `jupyter execute tutorials/02_tce_pipeline.ipynb`
# (the collector's worker processes are started with "spawn", which re-runs a plain script).

# %%
import functools
import os

import matplotlib.pyplot as plt
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP
from torchrl.objectives.utils import ValueEstimators
from torchrl.weight_update import SharedMemWeightSyncScheme

from torchrl_tce.envs import drop_reset_copies, make_env
from torchrl_tce.layout import state_mask
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.normalization import RunningNorm
from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.modules.step_time import AppendStepTime
from torchrl_tce.objectives import TCELoss
from torchrl_tce.projections import make_projection
from torchrl_tce.transforms import SegmentSampler

plt.rcParams["figure.dpi"] = 64  # small figures keep the committed notebooks small

FAST = os.environ.get("TCE_TUTORIAL_FAST") == "1"  # the test suite runs a short version
ITERATIONS, EPISODES, EPOCHS = (3, 16, 5) if FAST else (15, 32, 10)
torch.manual_seed(0)

# %% [markdown]
# ## The env and the policy
#
# The env's action is a whole desired trajectory `("action", "pos" | "vel")` `[T, D]`; its
# observation is the context plus the boundary condition (`init_time`, `init_pos`,
# `init_vel`) the trajectory must start from. After the step, `("next", "step_obs")` holds the
# `T + 1` per-step states and `("next", "step", ...)` the per-step rewards, flags and validity.
# `full_context=True` makes the context the whole reset observation, which is what the paper's
# TCE policies read (the default gives the task's context entries, here the goal, which is
# BBRL's input); the trainer's configs choose the same way (`env.context`).

# %%
env = make_env("toy/point_mass", seed=0, full_context=True)
task = env.task
T, D = task.max_episode_steps, task.num_dof
context_dim = env.observation_spec["observation"].shape[-1]
state_dim = env.observation_spec["step_obs"].shape[-1]

mp = ProDMP(num_dof=D, num_basis=3, tau=1.0, alpha=10.0, dt=task.dt, auto_scale_basis=True)
net = GaussianMPPolicyNet(context_dim, mp.num_params, hidden=[32, 32], init_std=0.2)
actor, policy = make_mp_actor(net, mp, num_steps=T)
print(policy)

# %% [markdown]
# ## Critic, loss, value estimator, segments
#
# The critic is step-based: it reads the per-step states where the env put them and writes one
# value per state. `AppendStepTime` adds each state's time `j dt` to it: the return still to come
# depends on the time left, which the observation does not carry. The input is normalised with
# running statistics that the loop updates explicitly (a forward pass inside the loss never
# moves them).

# %%
step_time = AppendStepTime(task.dt)
obs_norm = RunningNorm(state_dim + 1)
critic = TensorDictModule(
    nn.Sequential(step_time, obs_norm, MLP(in_features=state_dim + 1, out_features=1, num_cells=[32, 32])),
    in_keys=[("next", "step_obs")], out_keys=[("next", "step_value")])
loss = TCELoss(actor, critic, mp, make_projection("kl", eps_mean=0.5, eps_cov=0.05))
loss.make_value_estimator(ValueEstimators.GAE, gamma=1.0, lmbda=0.95)  # SegmentAdvantage
sampler = SegmentSampler(num_steps=T, num_boundaries=10, seed=0)
print("the loss reads:", loss.in_keys)

# %% [markdown]
# ## The loop
#
# Per iteration: collect episodes; update the critic's input statistics; draw one set of
# segments for the batch; compute the advantages over the whole batch (so they are normalised
# over it); then epochs of minibatches from a replay buffer sampled without replacement, as
# TorchRL's PPO does. `loss(td)` works on a shallow copy: the stored batch is never modified.
#
# The workers need a picklable env factory; `drop_reset_copies()` removes the zero copies of
# the per-step data that TorchRL's data layout puts at the root of every transition.

# %%
env_fns = [functools.partial(make_env, "toy/point_mass", seed=seed, full_context=True) for seed in (1, 2)]
collector = MultiSyncCollector(env_fns, policy, frames_per_batch=EPISODES,
                               total_frames=EPISODES * ITERATIONS,
                               exploration_type=ExplorationType.RANDOM,
                               postproc=drop_reset_copies(), auto_register_policy_transforms=False,
                               # workers keep their weights until update_policy_weights_()
                               weight_sync_schemes={"policy": SharedMemWeightSyncScheme(atomic=True)})
collector.set_seed(0)
buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(EPISODES), sampler=SamplerWithoutReplacement(),
                                batch_size=EPISODES // 2)
optimizer = torch.optim.Adam(loss.parameters(), lr=3e-3)
returns = []
for iteration, batch in enumerate(collector):
    batch = batch.reshape(-1)                        # [workers, frames] -> episodes
    obs_norm.update(step_time(batch["next", "step_obs"]), state_mask(batch["next", "step", "valid"]))
    sampler(batch)                                   # ("segments", "index") [N, K, 2]
    with torch.no_grad():
        loss.value_estimator(batch)                  # values, targets, ("segments", "advantage")
    buffer.empty()
    buffer.extend(batch)
    for _ in range(EPOCHS):
        for minibatch in buffer:
            out = loss(minibatch)
            total = out["loss_objective"] + out["loss_trust_region"] + out["loss_entropy"] + out["loss_critic"]
            optimizer.zero_grad()
            total.backward()
            optimizer.step()
    collector.update_policy_weights_()
    loss.iteration += 1                              # the projection's entropy schedule, if any
    returns.append(float(batch["next", "reward"].mean()))
    print(f"iteration {iteration}: return {returns[-1]:7.2f}, KL mean before projection "
          f"{float(out['kl_mean_before']):.3f}, ratio max {float(out['ratio_max']):.2f}")
collector.shutdown()

plt.figure(figsize=(6, 3))
plt.plot(returns, "o-")
plt.xlabel("iteration")
plt.ylabel("mean episode return")
plt.title("TCE on the point mass")
plt.show()
assert all(torch.isfinite(torch.tensor(returns)))
if not FAST:
    assert max(returns[-3:]) > returns[0] + 3, returns

# %% [markdown]
# ## Segments on a replay buffer
#
# `SegmentSampler` also works as a replay-buffer transform: every sample then gets **new**
# segments. Whatever was computed from the old ones (advantages, validity, old
# log-likelihoods) lives inside the `"segments"` container that a new draw replaces, so it can
# never be reused by mistake; `loss(sample)` recomputes the advantages, normalised over the
# sample.

# %%
single = Collector(make_env("toy/point_mass", seed=3, full_context=True), policy, frames_per_batch=16, total_frames=16,
                   postproc=drop_reset_copies(), auto_register_policy_transforms=False)
episodes = next(iter(single)).reshape(-1)
single.shutdown()
replay = TensorDictReplayBuffer(storage=LazyTensorStorage(16), batch_size=8,
                                transform=SegmentSampler(num_steps=T, num_boundaries=10, mode="random"))
replay.extend(episodes)
sample = replay.sample()
print("segments of the sample:", sample["segments", "index"][0, :3].tolist())
out = loss(sample)
assert abs(float(out["ratio_mean"]) - 1) < 1e-3  # the policy that collected them: ratio 1
print({k: round(float(v.detach()), 3) for k, v in out.items() if k.startswith("loss")})

# %% [markdown]
# ## The trainer's pieces
#
# `make_tce(cfg)` builds exactly these components from a run config, as the trainer
# (`python -m torchrl_tce.train`) uses them; `tce.prepare(batch)` is the trainer's per-batch
# preparation (statistics, segments, advantages, cached old log-likelihoods).

# %%
from pathlib import Path  # noqa: E402

from torchrl_tce.trainers import load_config, make_tce  # noqa: E402

root = next(p for p in [Path.cwd(), *Path.cwd().parents] if (p / "configs").is_dir())
tce = make_tce(load_config(root / "configs" / "tce_point_mass.yaml"))
prepared = tce.prepare(episodes.clone())
print(sorted(prepared["segments"].keys()), tce.loss(prepared)["loss_objective"])
