# TCE std (the paper's ablation): the official TCE run with a diagonal covariance.
base: tce_box_pushing_random_init_dense.yaml
experiment: tce_std_box_pushing_random_init_dense
policy:
  diagonal_cov: true
