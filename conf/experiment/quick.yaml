# @package _global_
# The default sweep (`make sweep`): RandomDirection's four reward x observation variants,
# in the thesis's goal frame and the fixed absolute one, 2 seeds: 16 short runs, two at a
# time (one per core) through the MPI launcher.
defaults:
  - override /hydra/launcher: mpi

name: quick
epochs: 5
protocol:
  n_cycles: 10
hydra:
  launcher:
    max_parallel: 2
    ranks: 1
  sweeper:
    params:
      goal_frame: thesis,absolute
      reward_type: sparse,dense
      observation_type: discrete,continuous
      seed: 0,1
