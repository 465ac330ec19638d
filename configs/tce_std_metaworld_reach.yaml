# Fast TCE std on Meta-World reach-v3: the default config (tce_metaworld_reach.yaml) with a
# diagonal covariance.
base: tce_metaworld_reach.yaml
experiment: tce_std_metaworld_reach
policy:
  diagonal_cov: true
