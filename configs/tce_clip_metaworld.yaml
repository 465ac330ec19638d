# TCE with PPO-style ratio clipping instead of the projection on any Meta-World v3 task.
base: tce_metaworld.yaml
experiment: tce_clip_metaworld
projection:
  name: none
  entropy_schedule: none
train:
  clip_epsilon: 0.2
