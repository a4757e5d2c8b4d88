# @package _global_
# A goal curriculum (docs/environments.md, Goal curriculum) against none: agent=her_fast with
# collision=slide (the fastest collision mode, docs/results/collision_modes) on WallNear,
# WallFar and Office, measured as time_to_solve measures (each run stops once its test
# success, on the task's own goals, holds 0.9 for 2 epochs, within 75 epochs of 10 cycles),
# seeds 0-2, a seed's two runs side by side:
#   python -m octosweep -m +experiment=goal_curriculum
# Its page: docs/results/goal_curriculum.
defaults:
  - time_to_solve
  - _self_

name: goal_curriculum
collision: slide
hydra:
  sweeper:
    params:
      seed: 0,1,2
      +cell: wall_near,wall_far,office
      agent: her_fast
      curriculum.goal_scale: null,0.25
