# @package _global_
# The thesis's RandomDirection study (fig. 4.2): its four reward x observation variants
# x 5 seeds, 100 epochs, in the thesis's goal frame.
defaults:
  - override /hydra/launcher: mpi

name: thesis_random_direction
epochs: 100
goal_frame: thesis
hydra:
  launcher:
    max_parallel: 2
    ranks: 1
  sweeper:
    params:
      task: random_direction
      reward_type: sparse,dense
      observation_type: discrete,continuous
      seed: 0,1,2,3,4
