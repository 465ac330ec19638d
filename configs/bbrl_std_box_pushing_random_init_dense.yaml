# BBRL std: BBRL cov with a diagonal covariance (one std per ProDMP parameter, projected on
# its diagonal).
base: bbrl_cov_box_pushing_random_init_dense.yaml
experiment: bbrl_std_box_pushing_random_init_dense
policy:
  diagonal_cov: true
