"""Tutorial 2: TCE as TorchRL components in your own loop (a tiny point-mass task).

Run: python tutorials/02_tce_pipeline.py

env (one step = one episode) -> policy (context -> Gaussian over ProDMP weights -> trajectory)
-> Collector -> SegmentSampler -> SegmentAdvantage (via the loss) -> TCELoss (projected).
"""

import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP

from torchrl_tce.envs import make_env
from torchrl_tce.modules import ProDMP
from torchrl_tce.modules.policy import GaussianMPPolicyNet, make_mp_actor
from torchrl_tce.objectives import TCELoss
from torchrl_tce.projections import make_projection
from torchrl_tce.transforms import SegmentSampler

torch.manual_seed(0)
env = make_env("toy/point_mass", seed=0)  # 2-D point mass, 50 steps of 0.02 s, context = goal
task = env.task
T, D = task.max_episode_steps, task.num_dof
context_dim = env.observation_spec["observation"].shape[-1]
state_dim = env.observation_spec["step_obs"].shape[-1]

mp = ProDMP(num_dof=D, num_basis=3, tau=1.0, alpha=10.0, dt=task.dt, auto_scale_basis=True)
net = GaussianMPPolicyNet(context_dim, mp.num_params, hidden=[32, 32], init_std=0.2)
actor, policy = make_mp_actor(net, mp, num_steps=T)
critic = TensorDictModule(MLP(in_features=state_dim, out_features=1, num_cells=[32, 32]),
                          in_keys=["step_obs"], out_keys=["state_value"])
loss = TCELoss(actor.module[0], critic, mp, make_projection("kl", eps_mean=0.5, eps_cov=0.05))
loss.make_value_estimator(gamma=1.0, lmbda=0.95)
sampler = SegmentSampler(num_steps=T, dt=task.dt, num_boundaries=10, seed=0)

collector = Collector(env, policy, frames_per_batch=32, total_frames=32 * 8,
                      exploration_type=ExplorationType.RANDOM, auto_register_policy_transforms=False)
actor_opt = torch.optim.Adam(net.parameters(), lr=3e-3)
critic_opt = torch.optim.Adam(critic.parameters(), lr=3e-3)
returns = []
for i, batch in enumerate(collector):  # batch: 32 episodes, each one env step
    sampler(batch)                      # segment indices, times and sampled positions
    with torch.no_grad():
        loss.value_estimator(batch)     # step values, GAE targets, segment advantages
    for _ in range(20):                 # critic epochs, then policy epochs
        critic_opt.zero_grad()
        loss.critic_loss(batch)["loss_critic"].backward()
        critic_opt.step()
    for _ in range(20):
        out = loss.actor_loss(batch)
        actor_opt.zero_grad()
        (out["loss_objective"] + out["loss_trust_region"] + out["loss_entropy"]).backward()
        actor_opt.step()
    collector.update_policy_weights_()
    returns.append(float(batch["next", "reward"].mean()))
    print(f"iteration {i}: return {returns[-1]:7.2f}  KL mean before projection "
          f"{float(out['kl_mean_before']):.3f}  projected rows {float(out['frac_mean_projected']):.2f}")
collector.shutdown()
assert all(torch.isfinite(torch.tensor(returns)))
