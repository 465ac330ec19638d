# The Meta-World benchmark sweep: TCE (the fast reach config) and PPO on ten tasks at the
# default budget (800k env steps), seed 0. 20 runs; at 2 CPU cores per run.
name: metaworld10
out_dir: runs/sweeps
configs:
  - configs/tce_metaworld_reach.yaml
  - configs/ppo_metaworld.yaml
tasks:
  - metaworld/reach-v3
  - metaworld/push-v3
  - metaworld/drawer-open-v3
  - metaworld/window-open-v3
  - metaworld/faucet-open-v3
  - metaworld/plate-slide-v3
  - metaworld/handle-press-v3
  - metaworld/coffee-button-v3
  - metaworld/dial-turn-v3
  - metaworld/soccer-v3
seeds: [0]
cores_per_run: 2
analyze: true  # the smoothness table needs every run's analysis.json
