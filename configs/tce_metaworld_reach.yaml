# Fast default: TCE on Meta-World reach-v3, sized for a 2-core CPU (about 5 min).
# Reference Meta-World hyperparameters (docs/design.md §8, configs/tce_metaworld.yaml) except for a
# 20x / 10x wider trust region (eps_mean 0.1, eps_cov 0.005) and an initial std of 0.3: the
# reference bounds need far more than the ~100 iterations of this budget (with them, 1M steps
# gave a deterministic success of 0.42; docs/results/README.md).
experiment: tce_metaworld_reach
seed: 0
env:
  name: metaworld/reach-v3
  num_workers: 2
mp:
  num_basis: 8
  tau: 5.0
  alpha_phase: 3.0
  alpha: 10.0
  basis_bandwidth_factor: 5.0
  weights_scale: 0.1
  goal_scale: 0.1
  auto_scale_basis: true
  relative_goal: true
policy:
  hidden: [128, 128]
  init_std: 0.3
  lr: 3.0e-4
  epochs: 50
critic:
  hidden: [128, 128]
  lr: 3.0e-4
  epochs: 50
projection:
  name: kl
  eps_mean: 0.1
  eps_cov: 5.0e-3
  trust_region_coef: 1.0
segments:
  num_boundaries: 25
train:
  total_env_steps: 800000
  episodes_per_iter: 16
eval:
  every_iters: 10
  episodes: 10
log:
  checkpoint_every_iters: 10
