# @package _global_
# Issue 28's ablation: agent=her_fast trained on 16 generated buildings (seeds 0-15) with
# raycast observations and goals from the episode's start, 100 epochs (200,000 updates, about
# 1,600 CPU seconds a run on this 2-core machine), against each option alone and combined
# (conf/ablation/: one building instead of 16, scale-invariant stepping, a stack of 4 frames,
# both, sliding collisions), 5 seeds. Each run is evaluated on its own buildings (100
# episodes) and, when it ends, zero-shot (`transfer`) on 16 held-out buildings (seeds
# 1000-1015), Office's fixed episode, OfficeRandomized's random pairs and WallFar:
#   python -m octosweep -m +experiment=buildings_ablation
#   python -m analysis.report multirun/buildings_ablation   # its transfer matrix
# Without raycast there is nothing to ablate: the thesis's observation of another map has
# another shape, which the policy cannot read.
defaults:
  - _self_
  # After this file, so that a cell changes what it sets (ablation=one_building its buildings).
  - /ablation: base
  - override /task: building
  - override /agent: her_fast
  - override /hydra/launcher: local

name: buildings_ablation
observation_type: raycast
goal_frame: start
epochs: 100
task:
  eval_episodes: 100
  kwargs:
    map:
      seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
transfer:
  - task=building task.kwargs.map.seed=[1000,1001,1002,1003,1004,1005,1006,1007,1008,1009,1010,1011,1012,1013,1014,1015] task.eval_episodes=100
  - task=office
  - task=office_randomized
  - task=wall_far
hydra:
  launcher:
    max_parallel: 2
  sweeper:
    params:
      # Seeds slowest: a killed sweep leaves whole seeds of every cell done.
      seed: 0,1,2,3,4
      ablation: base,one_building,scale,memory,scale_memory,slide
