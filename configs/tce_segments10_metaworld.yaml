# The number-of-segments ablation on any Meta-World v3 task: the official Meta-World TCE run
# with 10 segment(s) per episode (11 boundaries).
base: tce_metaworld.yaml
experiment: tce_segments10_metaworld
segments:
  num_boundaries: 11
