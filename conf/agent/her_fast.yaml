# @package _global_
# her_ddpg with 3 x 128 networks instead of 3 x 256, whose cycles play a fifth of an
# episode: training rollouts of T / 5 steps (Office 200, the rooms and WallFar 40; at least
# 2, so RandomDirection keeps its T of 2), cut as time-limit ends, the next cycle from a
# fresh reset. Test rollouts keep the whole T.
# - 3 x 128: the best of the solve_fast search (conf/search/solve_fast.yaml; 12 trials on
#   WallFar and Office, seeds 1000-1002): WallFar on 3 of 3 seeds in half her_ddpg's CPU time;
#   3 x 64 and 2 x 64 solved it on 0 and 1 of 3.
# - Short rollouts (protocol.rollout_share), found after it, one change at a time on seeds
#   0-1 (updates to solve): WallFar 14,000 / 14,800 at T steps, 12,400 / 11,600 at 100,
#   6,400 / 12,000 at 50; Office 18,400 / 18,400 at T, 10,800 / 12,400 at 200, and not within
#   12,400 at 50 (its goals lie farther than 50 steps); RandomDirection at 1 step stayed at
#   0.2; Office seed 0 at 250 (T / 4): 14,400. More resets give more starts and goals per
#   update, and a cycle costs fewer steps.
# Tried on top of 3 x 128 and not kept: learning rates 2e-3 with 80 batches a cycle (it did
# not hold on fresh seeds: docs/results/her_fast_tuning), 80 batches alone, batch 128 or 512,
# gamma 0.98, a target update every gradient step; and on WallFar seeds 0-1, Polyak 0.9 and
# 3-step returns (agent.n_step=3: neither solved within 14,400 updates), 2 MPI ranks
# (11,600 / 16,800 updates, no less wall time a cycle on this 2-core machine).
# The side-by-side measurement on fresh seeds: docs/results/short_rollouts (Office and WallFar
# 3.3-3.4x faster than her_ddpg, 5/5; WallBlind only 4/5, so on WallBlind her_fast plays half
# of T: conf/tuned/her_fast_wall_blind.yaml). On RandomDirection it collects 16 episodes a
# cycle: conf/tuned/her_fast_random_direction.yaml.
# A preset of agent and protocol both, hence the global package.
defaults:
  - her_ddpg@agent
agent:
  name: her_fast
  hidden_size: 128
protocol:
  rollout_share: 0.2
