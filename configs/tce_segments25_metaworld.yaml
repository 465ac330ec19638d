# The number-of-segments ablation on any Meta-World v3 task: the official Meta-World TCE run
# with 25 segment(s) per episode (26 boundaries).
base: tce_metaworld.yaml
experiment: tce_segments25_metaworld
segments:
  num_boundaries: 26
