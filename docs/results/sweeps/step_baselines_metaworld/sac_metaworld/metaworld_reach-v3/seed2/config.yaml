experiment: sac_metaworld
algorithm: sac
seed: 2
device: cpu
resume: true
env:
  name: metaworld/reach-v3
  num_workers: 2
  task_kwargs: {}
  backend: local
  ray:
    address: null
    num_collectors: 2
    workers_per_collector: 1
    cpus_per_collector: 1.0
  invalid_trajectory: null
  context: null
mp:
  num_basis: 8
  tau: 2.0
  delay: 0.0
  alpha_phase: 3.0
  alpha: 10.0
  basis_bandwidth_factor: 3.0
  num_basis_outside: 0
  weights_scale: 1.0
  goal_scale: 1.0
  auto_scale_basis: true
  relative_goal: false
  disable_goal: false
  learn_tau: false
  learn_delay: false
  tau_bound: null
  delay_bound: null
policy:
  hidden:
  - 256
  - 256
  activation: relu
  contextual_cov: false
  diagonal_cov: false
  init_std: 1.0
  min_std: 1.0e-05
  lr: 0.0003
  weight_decay: 0.0
  epochs: 50
  minibatches: 1
  init: default
critic:
  hidden:
  - 256
  - 256
  activation: relu
  lr: 0.0003
  weight_decay: 0.0
  epochs: 50
  minibatches: 1
  init: default
  step_time: null
projection:
  name: kl
  eps_mean: 0.05
  eps_cov: 0.0005
  trust_region_coef: 1.0
  entropy_schedule: none
  entropy_target: null
  entropy_schedule_iters: null
  entropy_initial: null
  cpu_thread_pool: false
segments:
  num_boundaries: 25
  mode: fixed
advantage:
  gamma: 1.0
  lmbda: 0.95
  mode: value_subtraction
  normalize: true
train:
  total_env_steps: 800000
  time_limit_h: null
  episodes_per_iter: 16
  entropy_coef: 0.0
  segment_reg: 0.0001
  segment_reg_scope: each
  lr_final_factor: 0.01
  lr_schedule_iters: null
  max_grad_norm: null
  clip_epsilon: null
  set_variance: false
  dtype: float32
sac:
  action_bound: 2.0
  buffer_size: 1000000
  batch_size: 256
  updates_per_iter: 250
  learning_starts: 10000
  num_qvalue_nets: 2
  tau: 0.005
  alpha_init: 1.0
  alpha_lr: 0.0003
  fixed_alpha: false
  target_entropy: null
  reward_scale: 1.0
  learner_threads: 1
step:
  steps_per_iter: 1000
  envs_per_worker: 4
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  epochs: 10
  minibatch_size: 64
  target_kl: null
  critic_after_kl_stop: false
  critic_coef: 0.5
  entropy_coef: 0.0
  normalize_advantage: true
  normalize_obs: null
  noise_beta: 1.0
  gsde_resample_every: null
eval:
  every_iters: 80
  episodes: 10
  final_episodes: 50
  final_seed: 777
log:
  out_dir: docs/results/sweeps/step_baselines_metaworld/sac_metaworld/metaworld_reach-v3/seed2
  logger: csv
  checkpoint_every_iters: 20
  progress_bar: false
  video_every_iters: 0
  video_size:
  - 160
  - 120
