# @package _global_
# The default sweep (`make sweep`): RandomDirection's four reward x observation variants,
# in the thesis's goal frame and the fixed absolute one, 2 seeds: 16 short runs, two at a
# time (one per core) through the local launcher.
defaults:
  - override /hydra/launcher: local

name: quick
epochs: 5
protocol:
  n_cycles: 10
hydra:
  sweeper:
    params:
      goal_frame: thesis,absolute
      reward_type: sparse,dense
      observation_type: discrete,continuous
      seed: 0,1
