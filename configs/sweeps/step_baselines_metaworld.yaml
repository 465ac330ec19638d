# The step-based baselines against TCE on Meta-World reach-v3 and push-v3: PPO, TRPL, gSDE, SAC
# and PINK, seeds 0-2, at TCE's default budget (800k env steps, the budget of
# configs/tce_metaworld_reach.yaml, whose runs on both tasks are in docs/results/). 30 runs,
# 15-30 min each at 2 CPU cores per run; the sweep skips finished runs and resumes killed ones,
# so it can be spread over several sessions (keep each finished run's final_eval.json and
# history.csv in place).
name: step_baselines_metaworld
out_dir: runs/sweeps
configs:
  - configs/ppo_metaworld.yaml
  - configs/trpl_metaworld.yaml
  - configs/gsde_metaworld.yaml
  - configs/sac_metaworld.yaml
  - configs/pink_metaworld.yaml
tasks:
  - metaworld/reach-v3
  - metaworld/push-v3
seeds: [0, 1, 2]
cores_per_run: 2
analyze: true  # smoothness and action correlations of every finished run (analysis.json)
