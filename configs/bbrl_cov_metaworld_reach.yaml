# Fast BBRL cov on Meta-World reach-v3: bbrl_std_metaworld_reach.yaml with a full covariance.
base: bbrl_std_metaworld_reach.yaml
experiment: bbrl_cov_metaworld_reach
policy:
  diagonal_cov: false
