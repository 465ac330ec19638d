# The number-of-segments ablation on any Meta-World v3 task: the official Meta-World TCE run
# with 5 segment(s) per episode (6 boundaries).
base: tce_metaworld.yaml
experiment: tce_segments5_metaworld
segments:
  num_boundaries: 6
