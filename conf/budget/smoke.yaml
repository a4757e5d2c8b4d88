# @package _global_
# Two epochs of 2 cycles: runs the whole grid in a few minutes to check that it goes through.
epochs: 2
protocol:
  n_cycles: 2
