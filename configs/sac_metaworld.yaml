# SAC on Meta-World (step-based): the standard SAC settings (two Q-networks, Adam 3e-4,
# batch 256, tau 0.005, automatic temperature with target entropy -|A|, 1M buffer), 1000
# steps per iteration. One gradient step per 4 env steps (sac.updates_per_iter 250 per 1000)
# keeps an 800k-step run near an hour on a CPU; sac.updates_per_iter=null gives the usual
# one per step.
experiment: sac_metaworld
algorithm: sac
seed: 0
env:
  name: metaworld/reach-v3
  num_workers: 2
policy:
  hidden: [256, 256]
  activation: relu
  lr: 3.0e-4
critic:
  hidden: [256, 256]
  activation: relu
  lr: 3.0e-4
sac:
  buffer_size: 1000000
  batch_size: 256
  learning_starts: 10000
  updates_per_iter: 250
  tau: 0.005
  alpha_init: 1.0
step:
  steps_per_iter: 1000
  envs_per_worker: 4  # 2 workers x 4 copies x 125 steps per iteration
  gamma: 0.99
train:
  total_env_steps: 800000
eval:
  every_iters: 80
  episodes: 10
  final_episodes: 50
log:
  checkpoint_every_iters: 20
