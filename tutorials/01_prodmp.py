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
# # 1. ProDMP: smooth trajectories from a few parameters, and segment likelihoods
#
# TCE's policy outputs a Gaussian over the parameters of a **probabilistic dynamic movement
# primitive** (ProDMP). This notebook shows the three properties TCE builds on:
#
# 1. a parameter vector (basis weights + a goal per DoF) and a boundary condition (the robot's
#    current time, position and velocity) give a smooth trajectory that starts *exactly* there;
# 2. the trajectory is linear in the parameters, `y = H(t) w + c(t)`, so a Gaussian over `w`
#    is a Gaussian over the trajectory, in closed form;
# 3. TCE scores **segments**: the joint Gaussian of the positions at a segment's two boundary
#    times, computed without building the full `(D T)^2` trajectory covariance.
#
# Run it as a notebook, or as a script: `python tutorials/01_prodmp.py`.

# %%
import matplotlib.pyplot as plt
import torch
from tensordict import TensorDict

from torchrl_tce.modules import ProDMP, ProDMPModule

plt.rcParams["figure.dpi"] = 64  # small figures keep the committed notebooks small

torch.manual_seed(0)
# box-pushing-like settings on 2 DoF: 8 basis functions + a goal per DoF, 100 steps of 0.02 s
mp = ProDMP(num_dof=2, num_basis=8, tau=2.0, alpha=10.0, basis_bandwidth_factor=3.0,
            weights_scale=0.3, goal_scale=0.3, auto_scale_basis=True, dt=0.02, dtype=torch.float64)
T = 100
print(mp)
print("parameters:", mp.num_params)

# %% [markdown]
# ## A trajectory from a boundary condition
#
# `control_times(t0, T)` are the times `t_k = t0 + (k + 1) dt` of the `T` control steps: row
# `k` of the trajectory is the state wanted at the end of step `k`.

# %%
init_time = torch.tensor(0.0, dtype=torch.float64)
init_pos = torch.tensor([0.3, -0.1], dtype=torch.float64)
init_vel = torch.tensor([0.5, 0.0], dtype=torch.float64)
times = mp.control_times(init_time, num_steps=T)
params = torch.randn(mp.num_params, dtype=torch.float64)
pos, vel = mp.trajectory(params, init_time, init_pos, init_vel, times)

start_pos, start_vel = mp.trajectory(params, init_time, init_pos, init_vel, init_time[None])
assert torch.allclose(start_pos[0], init_pos) and torch.allclose(start_vel[0], init_vel)
print("at t0 the trajectory equals the boundary condition:", start_pos[0].tolist(), start_vel[0].tolist())

lmap = mp.linear_map(times, init_time, init_pos, init_vel)
assert torch.allclose(lmap.apply(params), pos)
print("H w + c reproduces the trajectory; H per DoF:", tuple(lmap.basis.shape))

# %% [markdown]
# ## A Gaussian over parameters is a Gaussian over trajectories
#
# With `w ~ N(mu, L L^T)` the positions at any set of times are Gaussian with mean `H mu + c`
# and covariance `H L L^T H^T` (`marginal_mean_cov`). Below: 20 sampled trajectories, and the
# closed-form mean and +-2 std band, which the samples fill. The variance is zero at `t0`: every
# sample starts at the boundary condition.

# %%
n = mp.num_params
a = torch.randn(n, n, dtype=torch.float64)
loc = 0.5 * torch.randn(n, dtype=torch.float64)
scale_tril = torch.linalg.cholesky(a @ a.T / n + 0.1 * torch.eye(n, dtype=torch.float64))
samples = loc + torch.randn(20, n, dtype=torch.float64) @ scale_tril.T
sample_pos, _ = mp.trajectory(samples, init_time, init_pos, init_vel, times)
mean, cov = mp.marginal_mean_cov(times, loc, scale_tril, init_time, init_pos, init_vel)
mean, std = mean.view(2, T).T, cov.diagonal().sqrt().view(2, T).T

fig, axes = plt.subplots(1, 2, figsize=(10, 3.2), sharex=True)
t = torch.cat([init_time[None], times]).numpy()
for dof, ax in enumerate(axes):
    for trajectory in sample_pos[..., dof]:
        ax.plot(t, torch.cat([init_pos[dof : dof + 1], trajectory]).numpy(), color="tab:blue", alpha=0.3, lw=0.8)
    m = torch.cat([init_pos[dof : dof + 1], mean[:, dof]]).numpy()
    s = torch.cat([torch.zeros(1, dtype=torch.float64), std[:, dof]]).numpy()
    ax.plot(t, m, color="k", label="closed-form mean")
    ax.fill_between(t, m - 2 * s, m + 2 * s, color="tab:orange", alpha=0.3, label="±2 std")
    ax.set(title=f"DoF {dof}", xlabel="time [s]")
axes[0].legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## Segment likelihoods
#
# TCE cuts a trajectory into segments between boundary indices `b_0 < b_1 < ...` and scores
# each segment by the joint density of the positions at its two ends (`2 D` numbers). For a
# shared covariance the segment covariances are computed once for the whole batch.
# A Monte Carlo check: the empirical mean and covariance of the sampled boundary positions
# match the closed form.

# %%
bounds = torch.arange(2, T, 8)                                          # 13 boundaries
segment_times = torch.stack([times[bounds[:-1]], times[bounds[1:]]], dim=-1)  # [K, 2]
dist = mp.segment_distribution(segment_times, loc, scale_tril, init_time, init_pos, init_vel)
print("segments:", dist.batch_shape, "event size:", dist.event_shape)

many = loc + torch.randn(20000, n, dtype=torch.float64) @ scale_tril.T
many_pos, _ = mp.trajectory(many, init_time, init_pos, init_vel, times)
ends = torch.stack([many_pos[:, bounds[:-1]], many_pos[:, bounds[1:]]], dim=-2)  # [S, K, 2, D]
values = ProDMP.flatten_dof_major(ends)                                          # [S, K, 2D]
empirical_cov = torch.einsum("ski,skj->kij", values - values.mean(0), values - values.mean(0)) / (len(many) - 1)
err_mean = (values.mean(0) - dist.mean).abs().max() / dist.stddev.max()
err_cov = (empirical_cov - dist.covariance_matrix).abs().max() / dist.covariance_matrix.abs().max()
print(f"Monte Carlo vs closed form: mean {err_mean:.3f} std, covariance {err_cov:.3f} relative")
assert err_mean < 0.05 and err_cov < 0.05

log_prob = dist.log_prob(values[:5])  # [5 trajectories, K segments]
fig, ax = plt.subplots(figsize=(7, 3))
for row in log_prob:
    ax.plot(bounds[:-1].numpy(), row.numpy(), "o-", alpha=0.7)
ax.set(xlabel="segment start index", ylabel="segment log-likelihood",
       title="log-likelihood of the segments of 5 sampled trajectories")
plt.show()

# %% [markdown]
# ## As a TensorDict module
#
# `ProDMPModule` reads the parameters and the boundary condition from a tensordict and writes
# the desired trajectory: it can follow a TorchRL `ProbabilisticActor` that samples the
# parameters (tutorial 2).

# %%
module = ProDMPModule(mp, num_steps=T)
td = TensorDict({"mp_params": samples[:4], "init_time": torch.zeros(4, 1, dtype=torch.float64),
                 "init_pos": init_pos.expand(4, 2), "init_vel": init_vel.expand(4, 2)}, batch_size=[4])
module(td)
assert torch.allclose(td["pos"], sample_pos[:4])
print(td["pos"].shape, td["vel"].shape)
