# TCE on box pushing, fixed box start, dense reward: the paper's official run
# (docs/design.md §8). Policy and critic lr from the official "list" for the dense variant.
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
  activation: leaky_relu
  init: orthogonal
  # the official start: softplus diagonal 0.99, plus min_std
  init_std: 0.9901
  min_std: 1.0e-4
  lr: 3.0e-4
  weight_decay: 5.0e-5
  epochs: 50
critic:
  hidden: [256, 256]
  activation: leaky_relu
  init: orthogonal
  lr: 1.0e-3
  weight_decay: 5.0e-5
  epochs: 50
projection:
  name: kl
  eps_mean: 0.05
  eps_cov: 5.0e-4
  trust_region_coef: 1.0
  # the entropy bound falls linearly from the initial policy's entropy to 0 per dimension
  # over the official run's 7500 iterations (this run's 20M steps are fewer iterations)
  entropy_schedule: linear
  entropy_target: 0.0
  entropy_schedule_iters: 7500
segments:
  num_boundaries: 25
advantage:
  gamma: 1.0
  lmbda: 0.95
train:
  total_env_steps: 20000000
  episodes_per_iter: 152
  dtype: float64
  # the official runs decay the lr over 10000 iterations (they stop at 7500)
  lr_schedule_iters: 10000
  lr_final_factor: 0.01
eval:
  every_iters: 25
  episodes: 50
  final_episodes: 100
log:
  checkpoint_every_iters: 10
