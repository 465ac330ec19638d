# Tiny smoke / learning-test task: a 2-D point mass that must reach a goal (50 steps).
experiment: tce_point_mass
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
  hidden: [32, 32]
  init_std: 0.2
  lr: 3.0e-3
  epochs: 20
critic:
  hidden: [32, 32]
  lr: 3.0e-3
  epochs: 20
projection:
  name: kl
  eps_mean: 0.5
  eps_cov: 0.05
segments:
  num_boundaries: 10
train:
  total_env_steps: 32000
  episodes_per_iter: 32
  lr_final_factor: 1.0
eval:
  every_iters: 5
  episodes: 16
log:
  checkpoint_every_iters: 5
  progress_bar: false
