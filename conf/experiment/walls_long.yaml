# @package _global_
# The tasks that thesis_repro's two_hours budget leaves at 0 % (WallBlind, WallNear,
# WallFar, Office) again at budget=long (5x the updates and episodes), absolute frame,
# 3 seeds, two runs at a time; about 50 min on 2 cores:
#   python -m octosweep -m +experiment=walls_long
#   python -m octosweep -m +experiment=walls_long goal_frame=relative   # the other fixed frame
defaults:
  - override /budget: long
  - override /hydra/launcher: local

name: walls_long
hydra:
  sweeper:
    params:
      # The longest runs first, so that the last ones to finish are short.
      +cell: office,wall_far,wall_blind,wall_near
      goal_frame: absolute
      seed: 0,1,2
