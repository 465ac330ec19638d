# SAC over MP parameters on box pushing, random initial box pose, dense reward: the off-policy
# episodic ablation (docs/design.md §10). The ProDMP of the official TCE run; one transition per
# episode (context -> 63 MP parameters -> return). No official settings exist for it: SAC's
# usual ones (2x256 networks, lr 3e-4, batch 256, Polyak 0.005, learned temperature), returns
# scaled by 0.01 (they are of order -100), parameters squashed into [-2, 2] (about twice the
# spread of TCE's initial policy), one gradient step per collected episode.
experiment: sac_mp_box_pushing_random_init_dense
algorithm: sac_mp
seed: 0
env:
  name: box_pushing_random_init_dense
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
  hidden: [256, 256]
  activation: relu
  lr: 3.0e-4
critic:
  hidden: [256, 256]
  activation: relu
  lr: 3.0e-4
sac:
  action_bound: 2.0
  buffer_size: 100000
  batch_size: 256
  learning_starts: 1024
  reward_scale: 0.01
train:
  total_env_steps: 20000000
  episodes_per_iter: 32
eval:
  every_iters: 100
  episodes: 50
  final_episodes: 100
log:
  checkpoint_every_iters: 50
