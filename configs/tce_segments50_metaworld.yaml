# The number-of-segments ablation on any Meta-World v3 task: the official Meta-World TCE run
# with 50 segment(s) per episode (51 boundaries).
base: tce_metaworld.yaml
experiment: tce_segments50_metaworld
segments:
  num_boundaries: 51
