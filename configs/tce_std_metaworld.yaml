# TCE std on any Meta-World v3 task: the official Meta-World TCE settings with a diagonal
# covariance.
base: tce_metaworld.yaml
experiment: tce_std_metaworld
policy:
  diagonal_cov: true
