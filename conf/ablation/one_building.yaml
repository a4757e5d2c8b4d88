# @package _global_
# Map variety off: building 0 alone, where the reference trains on 16.
task:
  kwargs:
    map:
      seed: [0]
