# @package _global_
# her_fast on RandomDirection collects 16 episodes a cycle instead of 2 (the thesis ran 16
# workers x 2). Evidence: docs/results/tuned_tasks/NOTES.md and README.md.
protocol:
  rollouts_per_cycle: 16
tuned: her_fast_random_direction  # what the run and its report name
