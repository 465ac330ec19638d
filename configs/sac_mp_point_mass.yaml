# SAC over MP parameters on the toy point mass: the CI-sized learning check of the off-policy
# episodic ablation (tce_point_mass.yaml's task and MP).
experiment: sac_mp_point_mass
algorithm: sac_mp
seed: 0
env:
  name: toy/point_mass
  num_workers: 0
mp:
  num_basis: 3
  tau: 1.0
  alpha: 10.0
  basis_bandwidth_factor: 3.0
  weights_scale: 1.0
  goal_scale: 1.0
  auto_scale_basis: true
  relative_goal: false
policy:
  hidden: [64, 64]
  activation: relu
  lr: 3.0e-4
critic:
  hidden: [64, 64]
  activation: relu
  lr: 3.0e-4
sac:
  action_bound: 1.5
  batch_size: 128
  learning_starts: 64
  # few episodes, many gradient steps: 4 per collected episode
  updates_per_iter: 128
  alpha_init: 0.01
  reward_scale: 0.1
train:
  total_env_steps: 32000
  episodes_per_iter: 32
eval:
  every_iters: 5
  episodes: 16
log:
  checkpoint_every_iters: 5
  progress_bar: false
