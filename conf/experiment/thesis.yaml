# @package _global_
# The thesis's room and office tasks (docs/environments.md, Tasks: sparse reward, continuous
# observation) x 5 seeds at the thesis's budget (budget=thesis: 100 epochs of 50 cycles), in
# the thesis's goal frame. Together with thesis_random_direction this is the thesis's whole grid.
defaults:
  - override /budget: thesis
  - override /hydra/launcher: local

name: thesis
goal_frame: thesis
hydra:
  sweeper:
    params:
      task: empty_deterministic,empty_randomized,wall_blind,wall_near,wall_far,office
      seed: 0,1,2,3,4
