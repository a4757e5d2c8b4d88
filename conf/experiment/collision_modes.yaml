# @package _global_
# What a blocked move does (docs/environments.md, Collisions): agent=her_fast with the
# thesis's collision=stay against slide on the four tasks with walls to hit, measured as
# time_to_solve measures (each run stops once solved, within 75 epochs of 10 cycles),
# seeds 0-4, a seed's two runs side by side:
#   python -m octosweep -m +experiment=collision_modes
# Its page: docs/results/collision_modes.
defaults:
  - time_to_solve
  - _self_

name: collision_modes
hydra:
  sweeper:
    params:
      seed: 0,1,2,3,4
      +cell: wall_near,wall_blind,wall_far,office
      agent: her_fast
      collision: stay,slide
