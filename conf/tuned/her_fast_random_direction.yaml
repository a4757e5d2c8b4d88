# @package _global_
# her_fast on RandomDirection collects 16 episodes a cycle instead of 2 (the thesis ran 16
# workers x 2). Its episodes are 2 steps long, so with 2 a cycle her_fast made 10 updates per
# env step; the plain SB3 peer (one update per env step) solved it in a third of the updates.
# Sparse reward, continuous observation, seeds 0-2, until test success first reached 0.9
# (updates, wall seconds): 2 a cycle 2,800 / 6,800 / 3,200, 27.5 / 69.0 / 33.3 s; 16 a cycle
# 2,000 / 1,200 / 2,000, 20.3 / 11.4 / 18.9 s; 64 a cycle the same updates, no faster.
protocol:
  rollouts_per_cycle: 16
