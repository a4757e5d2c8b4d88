# @package _global_
# her_fast on WallBlind plays training rollouts of half of T (100 steps) instead of a fifth:
# WallBlind sees nothing (visual range 0). Evidence: docs/results/tuned_tasks/NOTES.md and README.md.
protocol:
  rollout_share: 0.5
tuned: her_fast_wall_blind  # what the run and its report name
