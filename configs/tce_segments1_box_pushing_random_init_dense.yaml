# The number-of-segments ablation: the official TCE run with 1 segment(s) per episode
# (2 boundaries; the official run has 25 boundaries, 24 segments).
base: tce_box_pushing_random_init_dense.yaml
experiment: tce_segments1_box_pushing_random_init_dense
segments:
  num_boundaries: 2
