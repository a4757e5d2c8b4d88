# @package _global_
# The tuned preset against the defaults, side by side: agent=her_fast and her_ddpg on the six
# room and Office tasks and RandomDirection (sparse, continuous; the thesis's cells, +cell) in
# the absolute frame, on 5 seeds (0-4; the searches tune on 1000 on). Every run stops once its
# test success holds 0.9 for 2 epochs, within budget=long's 750 cycles (her_ddpg's 30,000
# updates), cut into epochs of 10 cycles (where a run can stop). A seed's two runs run at
# once, so both see the same machine.
#   python -m octosweep -m +experiment=time_to_solve
#   python -m analysis.results multirun/time_to_solve --out docs/results/<page>
# Its pages: docs/results/short_rollouts, time_to_solve, collision_fix.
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
