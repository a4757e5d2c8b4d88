# @package _global_
# The thesis's RandomDirection study (fig. 4.2): its four reward x observation variants x 5
# seeds at the thesis's budget (budget=thesis: 100 epochs of 50 cycles), in the thesis's goal frame.
defaults:
  - override /budget: thesis
  - override /hydra/launcher: local

name: thesis_random_direction
goal_frame: thesis
hydra:
  sweeper:
    params:
      task: random_direction
      reward_type: sparse,dense
      observation_type: discrete,continuous
      seed: 0,1,2,3,4
