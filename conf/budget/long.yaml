# @package _global_
# Five times two_hours: 15 epochs of the thesis's 50 cycles, 30,000 updates and 1,500
# training episodes per run (15 % of the thesis's budget), 750 target-network updates.
# Where two_hours stops the wall tasks just short of learning (docs/results/walls_long/).
epochs: 15
protocol:
  n_cycles: 50
