# PPO on Meta-World (step-based: one 4-D action per control step, 500 steps per episode).
# No official config exists for the step-based baselines (the official configs cover TCE and
# BBRL); these are the standard PPO settings for continuous control (GAE 0.95, gamma 0.99,
# clip 0.2, 10 epochs, Adam 3e-4, gradient norm 0.5, observation normalisation), with the
# batch of TCE's reach runs (16 episodes = 8000 steps per iteration) and its budget.
# trpl/gsde/sac/pink_metaworld.yaml change only what differs; pick the task with env.name.
experiment: ppo_metaworld
algorithm: ppo
seed: 0
env:
  name: metaworld/reach-v3
  num_workers: 2
policy:
  hidden: [128, 128]
  activation: tanh
  init: orthogonal
  init_std: 1.0
  min_std: 1.0e-4
  lr: 3.0e-4
critic:
  hidden: [128, 128]
  activation: tanh
  init: orthogonal
  lr: 3.0e-4
step:
  steps_per_iter: 8000
  envs_per_worker: 8  # 2 workers x 8 copies: one episode per copy per iteration
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  epochs: 10
  minibatch_size: 250
  critic_coef: 0.5
  entropy_coef: 0.0
  normalize_obs: true
train:
  total_env_steps: 800000
  lr_final_factor: 1.0
  max_grad_norm: 0.5
eval:
  every_iters: 10
  episodes: 10
  final_episodes: 50
log:
  checkpoint_every_iters: 10
