# BBRL cov on table tennis with perturbed initial joints: the official BBRL run (docs/design.md §8):
# one full-covariance Gaussian over the ProDMP parameters per episode, advantage = return -
# V(context), KL bounds 0.005 / 1e-3 with trust-region coefficient 25, the covariance set to the
# projected one after each step, 100 / 100 epochs, no lr schedule, float32, 1x256 tanh networks.
# The MP is TCE's (tau 0.75 after a 0.3 s delay, both fixed). A desired trajectory outside the
# joint limits is not simulated: one step with the mean violation as penalty (the original
# black-box execution; env.invalid_trajectory's default for bbrl, docs/design.md §9).
experiment: bbrl_cov_table_tennis_rnd_init
algorithm: bbrl
seed: 0
env:
  name: table_tennis_rnd_init
  num_workers: 2
  task_kwargs:
    max_episode_steps: 300  # the official runs' 300 steps of 0.008 s (the game allows 350)
mp:
  num_basis: 3
  tau: 0.75
  delay: 0.3
  alpha_phase: 3.0
  alpha: 25.0
  basis_bandwidth_factor: 3.0
  weights_scale: 0.7
  goal_scale: 0.1
  auto_scale_basis: true
  relative_goal: true
policy:
  hidden: [256]
  activation: tanh
  init: orthogonal
  # the official start: softplus diagonal 0.99, plus min_std
  init_std: 0.99001
  min_std: 1.0e-5
  lr: 3.0e-4
  weight_decay: 1.0e-5
  epochs: 100
critic:
  hidden: [256]
  activation: tanh
  init: orthogonal
  lr: 3.0e-4
  weight_decay: 1.0e-5
  epochs: 100
projection:
  name: kl
  eps_mean: 0.005
  eps_cov: 1.0e-3
  trust_region_coef: 25.0
advantage:
  gamma: 1.0
train:
  total_env_steps: 273600000
  episodes_per_iter: 76
  dtype: float32
  lr_final_factor: 1.0
  set_variance: true
eval:
  every_iters: 25
  episodes: 76
  final_episodes: 100
log:
  checkpoint_every_iters: 10
