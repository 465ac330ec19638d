# PPO with gSDE on Meta-World: ppo_metaworld.yaml with state-dependent exploration (the noise
# acts on the policy's last hidden features through a matrix drawn once per episode), with an
# initial std of 0.5 for unit-size features (the tanh features are smaller, so the initial
# exploration std is below 0.5).
base: ppo_metaworld.yaml
experiment: gsde_metaworld
algorithm: gsde
policy:
  init_std: 0.5
