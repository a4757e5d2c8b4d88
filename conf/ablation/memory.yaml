# @package _global_
# Memory (thesis 5.4.5): the observation is the last 4 frames.
frame_stack: 4
