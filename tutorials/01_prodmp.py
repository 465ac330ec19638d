"""Tutorial 1: movement primitives as smooth, parameterised trajectories (ProDMP).

Run: python tutorials/01_prodmp.py

1. A ProDMP maps a parameter vector (8 weights + 1 goal per DoF) and a boundary condition
   (the robot's current time, position and velocity) to a trajectory that starts exactly there.
2. It is linear in the parameters, so a Gaussian over parameters gives a Gaussian over the
   trajectory in closed form: TCE scores trajectory *segments* with it.
"""

import torch

from torchrl_tce.modules import ProDMP

torch.manual_seed(0)
mp = ProDMP(num_dof=2, num_basis=8, tau=2.0, alpha=10.0, basis_bandwidth_factor=3.0,
            weights_scale=0.3, goal_scale=0.3, auto_scale_basis=True, dt=0.02,
            dtype=torch.float64)
print(mp)

# 1. A trajectory from a boundary condition --------------------------------------------------
init_time = torch.tensor(0.0, dtype=torch.float64)
init_pos = torch.tensor([0.3, -0.1], dtype=torch.float64)
init_vel = torch.tensor([0.5, 0.0], dtype=torch.float64)
params = torch.randn(mp.num_params, dtype=torch.float64)
times = mp.control_times(init_time, num_steps=100)  # t_k = t0 + (k+1) dt
pos, vel = mp.trajectory(params, init_time, init_pos, init_vel, times)
print("trajectory", tuple(pos.shape), "first target", pos[0].tolist())
start_pos, start_vel = mp.trajectory(params, init_time, init_pos, init_vel, init_time[None])
assert torch.allclose(start_pos[0], init_pos) and torch.allclose(start_vel[0], init_vel)
print("at t0 the trajectory equals the boundary condition")

# 2. Linear in the parameters: y = H(t) w + c(t) ---------------------------------------------
lmap = mp.linear_map(times, init_time, init_pos, init_vel)
print("basis H per DoF", tuple(lmap.basis.shape), "offset c", tuple(lmap.offset.shape))
assert torch.allclose(lmap.apply(params), pos)
print("H w + c reproduces the trajectory")

# 3. Segment likelihoods under a full-covariance parameter Gaussian --------------------------
a = torch.randn(mp.num_params, mp.num_params, dtype=torch.float64)
scale_tril = torch.linalg.cholesky(a @ a.T / mp.num_params + 0.1 * torch.eye(mp.num_params, dtype=torch.float64))
bounds = torch.arange(0, 100, 10)                      # 10 boundaries -> 9 segments
segment_times = torch.stack([times[bounds[:-1]], times[bounds[1:]]], dim=-1)  # [9, 2]
dist = mp.segment_distribution(segment_times, params, scale_tril, init_time, init_pos, init_vel)
sample = params + scale_tril @ torch.randn(mp.num_params, dtype=torch.float64)
sample_pos, _ = mp.trajectory(sample, init_time, init_pos, init_vel, times)
segment_pos = torch.stack([sample_pos[bounds[:-1]], sample_pos[bounds[1:]]], dim=-2)  # [9, 2, D]
print("segment log-likelihoods of a sampled trajectory:",
      [round(v, 2) for v in dist.log_prob(ProDMP.flatten_dof_major(segment_pos)).tolist()])
