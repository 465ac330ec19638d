# Fast BBRL std on Meta-World reach-v3 (any task: env.name=metaworld/<task>-v3), the budget and
# trust region of the fast TCE default (tce_metaworld_reach.yaml: 800k env steps, eps 0.1 /
# 0.005, initial std 0.3) over the official BBRL Meta-World settings (bbrl_std_metaworld.yaml),
# for comparisons at the default budget.
base: bbrl_std_metaworld.yaml
experiment: bbrl_std_metaworld_reach
env:
  name: metaworld/reach-v3
policy:
  init_std: 0.3
projection:
  eps_mean: 0.1
  eps_cov: 5.0e-3
train:
  total_env_steps: 800000
eval:
  every_iters: 10
  episodes: 10
