# @package _global_
# Scale-invariant stepping (thesis 5.4.2): step and observation up to 4x where the tree is free.
step_levels: 2
