# SAC over MP parameters on any Meta-World v3 task (env.name=metaworld/<task>-v3): the ProDMP of
# the official Meta-World TCE run (36 parameters), SAC's usual settings (no official ones
# exist), returns scaled by 0.001 (they are of order 1000), one gradient step per episode.
base: sac_mp_box_pushing_random_init_dense.yaml
experiment: sac_mp_metaworld
env:
  name: metaworld/push-v3
mp:
  num_basis: 8
  tau: 5.0
  basis_bandwidth_factor: 5.0
  weights_scale: 0.1
  goal_scale: 0.1
  relative_goal: true
sac:
  reward_scale: 0.001
  learning_starts: 256
train:
  total_env_steps: 20000000
  episodes_per_iter: 16
eval:
  every_iters: 50
  episodes: 16
  final_episodes: 50
