# BBRL cov on box pushing, random initial box pose, temporally sparse reward: the official
# BBRL settings of the dense run, 76 episodes per iteration (the official list).
base: bbrl_cov_box_pushing_random_init_dense.yaml
experiment: bbrl_cov_box_pushing_random_init_temporal_sparse
env:
  name: box_pushing_random_init_temporal_sparse
train:
  episodes_per_iter: 76
