# Fast default: TCE on Meta-World reach-v3, sized for a 2-core CPU (about 5 min).
# The reference Meta-World ProDMP, segments, learning rates, epochs and episodes per iteration
# (docs/design.md §8, configs/tce_metaworld.yaml), with these differences: a 20x / 10x wider
# trust region (eps_mean 0.1, eps_cov 0.005) and an initial std of 0.3 (the reference bounds
# need far more than the ~100 iterations of this budget: with them, 1M steps gave a
# deterministic success of 0.42; docs/results/README.md); the schema's default networks (tanh,
# PyTorch's default init) instead of ReLU with orthogonal init; no entropy schedule; and the
# learning rates decaying to 1% over this run's 100 iterations instead of the official 7600.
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
