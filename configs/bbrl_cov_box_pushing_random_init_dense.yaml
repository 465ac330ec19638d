# BBRL cov on box pushing, random initial box pose, dense reward: the official BBRL settings
# (docs/design.md §8): one full-covariance Gaussian over the ProDMP parameters per episode,
# advantage = return - V(context), trust-region coefficient 10, the covariance set to the
# projected one after each step, no lr schedule, float32. The MP runs tau 1.5 as the official
# BBRL (its default), where TCE uses 2.0.
experiment: bbrl_cov_box_pushing_random_init_dense
algorithm: bbrl
seed: 0
env:
  name: box_pushing_random_init_dense
  num_workers: 2
mp:
  num_basis: 8
  tau: 1.5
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
  epochs: 20
critic:
  hidden: [256, 256]
  activation: leaky_relu
  init: orthogonal
  lr: 3.0e-4
  weight_decay: 5.0e-5
  epochs: 10
projection:
  name: kl
  eps_mean: 0.05
  eps_cov: 1.0e-3
  trust_region_coef: 10.0
advantage:
  gamma: 1.0
train:
  total_env_steps: 20000000
  episodes_per_iter: 152
  dtype: float32
  lr_final_factor: 1.0
  set_variance: true
eval:
  every_iters: 25
  episodes: 50
  final_episodes: 100
log:
  checkpoint_every_iters: 10
