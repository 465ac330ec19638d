# TCE on box pushing with the dense reward: reference hyperparameters (docs/design.md §8).
experiment: tce_box_pushing_dense
seed: 0
env:
  name: box_pushing_dense
  num_workers: 2
mp:
  num_basis: 8
  tau: 2.0
  alpha_phase: 3.0
  alpha: 10.0
  basis_bandwidth_factor: 3.0
  weights_scale: 0.3
  goal_scale: 0.3
  auto_scale_basis: true
  relative_goal: false
policy:
  hidden: [128, 128]
  lr: 3.0e-4
  epochs: 50
critic:
  hidden: [256, 256]
  lr: 1.0e-3
  epochs: 50
projection:
  name: kl
  eps_mean: 0.05
  eps_cov: 5.0e-4
  trust_region_coef: 1.0
segments:
  num_boundaries: 25
train:
  total_env_steps: 5000000
  episodes_per_iter: 152
eval:
  every_iters: 10
  episodes: 20
log:
  checkpoint_every_iters: 10
