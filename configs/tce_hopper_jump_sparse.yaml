# TCE on hopper jump, sparse reward: the paper's official run (docs/design.md §8 and the official
# configs): 64 episodes of 250 steps per iteration (32 envs x 2), 3000 iterations = 48M env
# steps, lr 1e-4 for both networks decayed over 10000 iterations, KL bounds 0.1 / 0.02, float64.
# The rewards from the lift-off on are collected onto the lift-off step (the envs' default;
# docs/design.md §13). Measures: max_height, goal_dist (success is not defined for this task).
experiment: tce_hopper_jump_sparse
seed: 0
env:
  name: hopper_jump_sparse
  num_workers: 2
mp:
  num_basis: 3
  tau: 0.8
  delay: 0.0
  alpha_phase: 3.0
  alpha: 10.0
  basis_bandwidth_factor: 3.0
  weights_scale: 1.0
  goal_scale: 1.0
  auto_scale_basis: true
  relative_goal: false
policy:
  hidden: [128, 128]
  activation: leaky_relu
  init: orthogonal
  # the official start: softplus diagonal 0.99, plus min_std
  init_std: 0.9901
  min_std: 1.0e-4
  lr: 1.0e-4
  weight_decay: 5.0e-5
  epochs: 50
critic:
  hidden: [128, 128]
  activation: leaky_relu
  init: orthogonal
  lr: 1.0e-4
  weight_decay: 5.0e-5
  epochs: 50
projection:
  name: kl
  eps_mean: 0.1
  eps_cov: 0.02
  trust_region_coef: 1.0
segments:
  num_boundaries: 25
advantage:
  gamma: 1.0
  lmbda: 0.95
train:
  total_env_steps: 48000000
  episodes_per_iter: 64
  dtype: float64
  lr_schedule_iters: 10000
  lr_final_factor: 0.01
eval:
  every_iters: 25
  episodes: 64
  final_episodes: 100
log:
  checkpoint_every_iters: 10
