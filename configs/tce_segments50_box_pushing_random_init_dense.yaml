# The number-of-segments ablation: the official TCE run with 50 segment(s) per episode
# (51 boundaries; the official run has 25 boundaries, 24 segments).
base: tce_box_pushing_random_init_dense.yaml
experiment: tce_segments50_box_pushing_random_init_dense
segments:
  num_boundaries: 51
# With 51 boundaries on 100 steps the reference's placement rule (stride T // 51 = 1 from a
# random offset in [0, 50)) scores 50 one-step segments on 50 consecutive steps.
