# @package _global_
# her_fast on WallBlind plays training rollouts of half of T (100 steps) instead of a fifth.
# WallBlind sees nothing (visual range 0), and 40-step rollouts left it short: on seeds 0-4
# (docs/results/short_rollouts) seed 4 never solved in 30,000 updates and the others took
# 11,200 / 20,800 / 23,200 / 14,000 updates; with 100 steps, 13,600 / 13,200 / 11,200 / 12,000
# and 10,400: all 5, median 12,000 (whole episodes took 12,000 on seed 4). On WallFar, which
# sees the wall, 100 steps took more updates than 40: 12,400 / 11,600 against 9,200 / 9,200
# on seeds 0-1.
protocol:
  rollout_share: 0.5
