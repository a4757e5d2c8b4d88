# @package _global_
# How much of RandomDirection's success is the way an episode ends and is counted
# (docs/environments.md, Success and episode end): its four cells (conf/cell/random_direction_*)
# x 5 seeds at budget=two_hours, her_ddpg, two runs at a time through the local launcher, in
#   the fixed frames (relative, absolute) under both protocol.episode_end values: terminate
#     (octosweep's: the first success ends the episode and counts) and fixed_horizon (the
#     thesis's agent, baselines' HER: T steps, is_success at the last one), 80 runs;
#   the thesis frame under fixed_horizon only, as the thesis ran it, 20 runs.
# Hydra's sweeps are products, so the thesis frame is a second command on the same preset
# (its overrides replace the sweep's; the runs share the sweep directory):
#   python -m octosweep -m +experiment=random_direction_counting
#   python -m octosweep -m +experiment=random_direction_counting goal_frame=thesis protocol.episode_end=fixed_horizon
# A killed sweep started again skips the runs that finished and resumes the others.
defaults:
  - override /budget: two_hours
  - override /hydra/launcher: local

name: random_direction_counting
hydra:
  sweeper:
    params:
      +cell: random_direction_sparse_continuous,random_direction_sparse_discrete,random_direction_dense_continuous,random_direction_dense_discrete
      goal_frame: relative,absolute
      protocol.episode_end: terminate,fixed_horizon
      seed: 0,1,2,3,4
