# TCE on box pushing, random initial box pose, dense reward: the config with the schedules scaled
# to 20M steps (tce_fast20m_box_pushing_random_init_dense.yaml) at half its batch, 38 episodes
# per iteration (docs/results/README.md, "38 episodes per iteration": seed 0 followed the
# 76-episode run's curve per env step to 8.9M steps, no gain).
# In the runs of that config the covariance bound is active in every iteration and the mean bound
# for 78% of the contexts, so the trust region, not the data, sets how far the policy moves per
# iteration; halving the batch from 152 to 76 episodes was the largest gain per env step so far.
# Half the batch again gives twice the updates per env step. The schedules stay scaled to the
# run: the entropy bound reaches its target at the last iteration (null = the run's 5264) and the
# lr decays over 7018 iterations (the official ratio 10000 / 7500), ending at the factor 0.2575.
base: tce_fast20m_box_pushing_random_init_dense.yaml
experiment: tce_38eps_box_pushing_random_init_dense
train:
  episodes_per_iter: 38
  lr_schedule_iters: 7018
eval:
  # every 100 iterations = every 380k env steps, the spacing of the 76-episode configs
  every_iters: 100
log:
  checkpoint_every_iters: 40
