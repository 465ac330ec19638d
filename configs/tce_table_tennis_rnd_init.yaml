# TCE on table tennis with perturbed initial joints: the paper's official run (docs/design.md §8
# and the official configs): fixed duration 0.75 s after a 0.3 s delay, 76 episodes of 300 steps
# per iteration (38 envs x 2), 12000 iterations, lr 3e-4 decayed over the run, KL bounds
# 0.005 / 2.5e-4. The rewards from the hit on are collected onto the hit's step and steps whose
# desired joints leave the limits are penalised (the envs' defaults; docs/design.md §9).
experiment: tce_table_tennis_rnd_init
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
  epochs: 50
critic:
  hidden: [256, 256]
  activation: leaky_relu
  init: orthogonal
  lr: 3.0e-4
  weight_decay: 1.0e-5
  epochs: 50
projection:
  name: kl
  eps_mean: 0.005
  eps_cov: 2.5e-4
  trust_region_coef: 1.0
segments:
  num_boundaries: 25
advantage:
  gamma: 1.0
  lmbda: 0.95
train:
  total_env_steps: 273600000
  episodes_per_iter: 76
  lr_schedule_iters: 12000
  lr_final_factor: 0.01
eval:
  every_iters: 25
  episodes: 76
  final_episodes: 100
log:
  checkpoint_every_iters: 10
