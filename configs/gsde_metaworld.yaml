# PPO with gSDE on Meta-World: ppo_metaworld.yaml with state-dependent exploration (the noise
# acts on the policy's last hidden features through a matrix drawn at every reset and every 4
# steps), with an initial std of 0.5 for unit-size features (the tanh features are smaller, so
# the initial exploration std is about 0.16).
base: ppo_metaworld.yaml
experiment: gsde_metaworld
algorithm: gsde
policy:
  init_std: 0.5
step:
  # gSDE's std is far below PPO's (0.16 at the start, 0.075 late on reach, against PPO's 1.0
  # and 0.83), so a step of the mean weighs far more: without a bound 91% of an update's last
  # minibatch is clipped (reach, seed 0) and its success ends at 0.42-0.68; the update ends
  # once a minibatch's KL passes 1.5 x 0.01 (docs/results/README.md, Meta-World sweep);
  # training the critic on after that stop (step.critic_after_kl_stop) did not help
  target_kl: 0.01
  # one noise matrix per 500-step episode explores too little for push (0.00 in all three
  # seeds); redrawn every 4 steps, push reaches 0.20 / 0.30 / 0.10 (docs/results/README.md)
  gsde_resample_every: 4
