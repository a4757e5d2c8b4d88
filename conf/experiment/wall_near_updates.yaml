# @package _global_
# Does WallNear's stall (docs/results/: 0 % test success at budget=two_hours while noisy
# training episodes get through) come from too little training, or from too few target
# updates? WallNear, absolute frame, budget=long: 15 epochs of 50 cycles (the thesis's
# cycles per epoch, so 750 target-network updates where two_hours has 150), with
#   n_batches=40: 30,000 updates (5x two_hours) and 1,500 training episodes,
#   n_batches=8:   6,000 updates (as two_hours), the same 1,500 training episodes;
# x 3 seeds, two runs at a time:
#   python -m octosweep -m +experiment=wall_near_updates
defaults:
  - override /budget: long
  - override /task: wall_near
  - override /hydra/launcher: local

name: wall_near_updates
goal_frame: absolute
hydra:
  sweeper:
    params:
      protocol.n_batches: 40,8
      seed: 0,1,2
