# BBRL std on any Meta-World v3 task (override env.name=metaworld/<task>-v3): the official
# BBRL Meta-World settings (docs/design.md §8): diagonal covariance, 4 basis functions, 2x32
# relu networks, 100/100 epochs, trust-region coefficient 10, the covariance set to the
# projected one, no lr schedule.
experiment: bbrl_std_metaworld
algorithm: bbrl
seed: 0
env:
  name: metaworld/push-v3
  num_workers: 2
mp:
  num_basis: 4
  tau: 5.0
  alpha_phase: 3.0
  alpha: 10.0
  basis_bandwidth_factor: 5.0
  weights_scale: 0.1
  goal_scale: 0.1
  auto_scale_basis: true
  relative_goal: true
policy:
  hidden: [32, 32]
  activation: relu
  init: orthogonal
  diagonal_cov: true
  # the official start: softplus diagonal 0.99, plus min_std
  init_std: 0.99001
  min_std: 1.0e-5
  lr: 3.0e-4
  epochs: 100
critic:
  hidden: [32, 32]
  activation: relu
  init: orthogonal
  lr: 3.0e-4
  epochs: 100
projection:
  name: kl
  eps_mean: 0.005
  eps_cov: 5.0e-4
  trust_region_coef: 10.0
train:
  total_env_steps: 60000000
  episodes_per_iter: 16
  lr_final_factor: 1.0
  set_variance: true
eval:
  every_iters: 25
  episodes: 16
log:
  checkpoint_every_iters: 10
