# @package _global_
# Scale-invariant stepping and memory together.
step_levels: 2
frame_stack: 4
