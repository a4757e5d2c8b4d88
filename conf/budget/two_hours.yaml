# @package _global_
# thesis_repro's default: the whole grid (150 runs) in about 2 hours on 2 cores, two runs at a
# time. A run is 15 epochs of 10 cycles (the thesis's cycle: 2 training episodes, 40 updates
# of batch 256): 6,000 updates and 300 training episodes, 3 % of the thesis's 200,000
# updates per run, with 1 worker where it had 16.
epochs: 15
protocol:
  n_cycles: 10
