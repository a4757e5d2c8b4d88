# @package _global_
# The thesis's whole grid (docs/environments.md, Tasks) in its own goal frame and in the two
# fixed ones, to reproduce its failure and show the fix (docs/results/): 10 cells (6 room and
# office tasks; RandomDirection x 4 reward/observation variants) x goal_frame thesis,
# relative, absolute x 5 seeds = 150 runs of her_ddpg, two at a time.
# Episodes run as the thesis's agent ran them (protocol.episode_end=fixed_horizon: baselines'
# HER stepped every episode T steps and counted is_success at the last step only), in every
# frame, so that the goal frame is the only change; +experiment=random_direction_counting
# measures what octosweep's own episode end (terminate) changes.
#   python -m octosweep -m +experiment=thesis_repro               # budget=two_hours
#   python -m octosweep -m +experiment=thesis_repro budget=smoke  # or budget=thesis
defaults:
  - override /budget: two_hours
  - override /hydra/launcher: local

name: thesis_repro
hydra:
  sweeper:
    params:
      # The longest runs first, so that the last ones to finish are short.
      +cell: office,wall_far,wall_near,wall_blind,empty_randomized,empty_deterministic,random_direction_sparse_continuous,random_direction_sparse_discrete,random_direction_dense_continuous,random_direction_dense_discrete
      goal_frame: thesis,relative,absolute
      # A sweep parameter, not a plain key: it names the run directories, so a sweep directory
      # holding runs of the terminate protocol does not take them for these.
      protocol.episode_end: fixed_horizon
      seed: 0,1,2,3,4
