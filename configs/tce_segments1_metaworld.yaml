# The number-of-segments ablation on any Meta-World v3 task: the official Meta-World TCE run
# with 1 segment(s) per episode (2 boundaries).
base: tce_metaworld.yaml
experiment: tce_segments1_metaworld
segments:
  num_boundaries: 2
