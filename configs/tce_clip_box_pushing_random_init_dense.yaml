# TCE with PPO-style ratio clipping instead of the trust-region projection (the paper's
# ablation): the official TCE run, no projection, segment ratios clipped to [0.8, 1.2].
base: tce_box_pushing_random_init_dense.yaml
experiment: tce_clip_box_pushing_random_init_dense
projection:
  name: none
  entropy_schedule: none
train:
  clip_epsilon: 0.2
