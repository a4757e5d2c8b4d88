# @package _global_
# The thesis's grid (SPEC section 5) x 5 seeds, 100 epochs, in the thesis's goal frame.
name: thesis
epochs: 100
goal_frame: thesis
hydra:
  sweeper:
    params:
      task: empty_deterministic,empty_randomized,wall_blind,wall_near,wall_far,office
      seed: 0,1,2,3,4
