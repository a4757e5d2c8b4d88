# @package _global_
# The tuned preset against the defaults, side by side: agent=her_fast (conf/agent/her_fast.yaml:
# the solve_fast search's 3 x 128, with short rollouts) and her_ddpg on the six room and Office tasks and RandomDirection
# (sparse, continuous; the thesis's cells, +cell) in the absolute frame, on 5 seeds (0-4; the search ran on 1000-1002).
# Every run stops once its test success holds 0.9 for 2 epochs, within budget=long's 750
# cycles (her_ddpg's 30,000 updates, which solve the wall tasks and Office), cut into epochs
# of 10 cycles as in the search: an epoch is where a run can stop, and long's 50-cycle epochs
# would make 100 cycles the least time to solve.
# Each seed's pair of runs runs at once, two runs at a time, so both see the same machine.
#   python -m octosweep -m +experiment=time_to_solve
#   python -m analysis.results multirun/time_to_solve --out docs/results/<page>
# (docs/results/short_rollouts: both agents on Office and WallFar, her_fast on the other
# rooms; docs/results/time_to_solve: every task, her_fast before its short rollouts, which
# protocol.rollout_share=1 gives back).
defaults:
  - override /hydra/launcher: local

name: time_to_solve
goal_frame: absolute
epochs: 75
protocol:
  n_cycles: 10
stop:
  threshold: 0.9
  patience: 2
hydra:
  sweeper:
    params:
      # Seeds slowest and the agent fastest: a seed's two runs side by side, and a killed
      # sweep leaves whole seeds of every task done.
      seed: 0,1,2,3,4
      +cell: office,wall_far,wall_blind,wall_near,empty_randomized,empty_deterministic,random_direction_sparse_continuous
      agent: her_fast,her_ddpg
