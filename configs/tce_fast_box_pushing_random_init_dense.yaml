# TCE on box pushing, random initial box pose, dense reward: a faster config than the official
# one at a 20M-step budget (docs/results/README.md, "A config for 20M steps").
# Two changes from tce_box_pushing_random_init_dense.yaml:
# - 76 episodes per iteration instead of 152 (the official temporally sparse runs use 76). In
#   the official dense runs the covariance bound is active in 99.6% of the iterations and the
#   mean bound for 64% of the contexts, so how far each update may move limits the run; half
#   the batch gives twice the updates per env step;
# - a float32 learner (benchmarks/bench_update.py at 76 episodes: 2.1 s against 5.1 s in float64).
# The entropy bound (over 7500 iterations) and the LR decay (over 10000) keep their horizons in
# iterations, so per env step both fall twice as fast.
base: tce_box_pushing_random_init_dense.yaml
experiment: tce_fast_box_pushing_random_init_dense
train:
  episodes_per_iter: 76
  dtype: float32
eval:
  # every 50 iterations = every 380k env steps, the official config's spacing in env steps
  every_iters: 50
log:
  checkpoint_every_iters: 20
