# PPO with gSDE on box pushing (random initial box pose, dense reward):
# ppo_box_pushing_random_init_dense.yaml with state-dependent exploration.
base: ppo_box_pushing_random_init_dense.yaml
experiment: gsde_box_pushing_random_init_dense
algorithm: gsde
policy:
  init_std: 0.5
  # at PPO's 3e-4 an update moves gSDE's policy far beyond PPO's clip range (clip fraction
  # 0.87 at the end of an update against PPO's 0.16) and its evaluation fell after 25 iterations;
  # 1e-4 was the best of 3e-4 / 1e-4 / 3e-5 over 50 iterations, but a longer run overshoots
  # again once the exploration has shrunk (docs/results/README.md, box pushing, "gSDE")
  lr: 1.0e-4
