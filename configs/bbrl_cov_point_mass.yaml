# BBRL cov (full covariance, covariance set to the projected one) on the toy point mass: the
# CI-sized learning check of the black-box episodic baseline (tce_point_mass.yaml's task and
# networks; BBRL's own epochs and trust-region coefficient).
experiment: bbrl_cov_point_mass
algorithm: bbrl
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
  epochs: 10
projection:
  name: kl
  eps_mean: 0.5
  eps_cov: 0.05
  trust_region_coef: 10.0
train:
  total_env_steps: 32000
  episodes_per_iter: 32
  lr_final_factor: 1.0
  set_variance: true
eval:
  every_iters: 5
  episodes: 16
log:
  checkpoint_every_iters: 5
  progress_bar: false
