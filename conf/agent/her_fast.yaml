# @package _global_
# her_ddpg with 3 x 128 networks, learning rates 2e-3 and 80 batches a cycle: the tuned preset.
# Where it comes from:
# - 3 x 128: the best of the solve_fast search (conf/search/solve_fast.yaml; 12 trials on
#   WallFar and Office, seeds 1000-1002). Its trial 7 solved WallFar on 3 of 3 seeds, where
#   3 x 64 and 2 x 64 solved it on 0 and 1 of 3; none of the 12 solved Office in 90 s.
# - The rest: one change at a time from there, on WallFar, seeds 1000-1001 (updates to solve):
#   80 batches a cycle solved in as many updates as 40 (16,000-16,800), with half the rollouts;
#   then learning rates 2e-3 in 12,800-14,400 (3e-3: 13,600 and 25,600); batch 128 took
#   28,800-29,600; batch 512 10,800-12,000 at more CPU time; gamma 0.98 and a target update
#   every gradient step did not solve by 17,600-19,600.
# The side-by-side measurement on fresh seeds: docs/results/time_to_solve.
# This file sets protocol.n_batches too (the batches a cycle it was tuned with); an
# experiment's or the command line's protocol.n_batches still wins.
defaults:
  - her_ddpg@agent
agent:
  name: her_fast
  hidden_size: 128
  actor_lr: 0.002
  critic_lr: 0.002
protocol:
  n_batches: 80
