# @package _global_
# her_ddpg with 3 x 128 networks instead of 3 x 256, whose cycles play a fifth of an
# episode: training rollouts of T / 5 steps (Office 200, the rooms and WallFar 40; at least
# 2, so RandomDirection keeps its T of 2), cut as time-limit ends, the next cycle from a
# fresh reset. Test rollouts keep the whole T. Its values for WallBlind and RandomDirection:
# conf/tuned/her_fast_*.yaml.
# Evidence: docs/results/short_rollouts/NOTES.md (how it was found, what was tried and not
# kept) and docs/results/short_rollouts/README.md (against her_ddpg on fresh seeds).
# A preset of agent and protocol both, hence the global package.
defaults:
  - her_ddpg@agent
agent:
  name: her_fast
  hidden_size: 128
protocol:
  rollout_share: 0.2
