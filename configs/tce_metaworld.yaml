# TCE on any Meta-World v3 task (override env.name=metaworld/<task>-v3): the official Meta-World
# settings (docs/design.md §8): 2x128 ReLU networks, orthogonal init, linear entropy bound to 0,
# lr decay over the run's 7600 iterations (60.8M env steps).
experiment: tce_metaworld
seed: 0
env:
  name: metaworld/push-v3
  num_workers: 2
mp:
  num_basis: 8
  tau: 5.0
  alpha_phase: 3.0
  alpha: 10.0
  basis_bandwidth_factor: 5.0
  weights_scale: 0.1
  goal_scale: 0.1
  auto_scale_basis: true
  relative_goal: true
policy:
  hidden: [128, 128]
  activation: relu
  init: orthogonal
  # the official start: softplus diagonal 0.99, plus min_std
  init_std: 0.99001
  min_std: 1.0e-5
  lr: 3.0e-4
  epochs: 50
critic:
  hidden: [128, 128]
  activation: relu
  init: orthogonal
  lr: 3.0e-4
  epochs: 50
projection:
  name: kl
  eps_mean: 0.005
  eps_cov: 5.0e-4
  trust_region_coef: 1.0
  entropy_schedule: linear
  entropy_target: 0.0
segments:
  num_boundaries: 25
train:
  total_env_steps: 60800000
  episodes_per_iter: 16
eval:
  every_iters: 10
  episodes: 10
log:
  checkpoint_every_iters: 10
