# BBRL cov on any Meta-World v3 task: the official BBRL Meta-World settings with a full
# covariance (the official Meta-World BBRL is diagonal: bbrl_std_metaworld.yaml).
base: bbrl_std_metaworld.yaml
experiment: bbrl_cov_metaworld
policy:
  diagonal_cov: false
