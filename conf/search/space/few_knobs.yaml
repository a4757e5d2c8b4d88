# @package hydra.sweeper.params
# The four knobs that moved time to solve most by hand, around her_ddpg's values (in
# comments): a space a search of a few trials (solve_cheap, make tune) can cover.
protocol.rollout_share: tag(log, interval(0.05, 1.0))      # 1 (a whole episode a rollout)
protocol.rollouts_per_cycle: tag(log, range(1, 9))         # 2
protocol.n_batches: tag(log, range(10, 161))               # 40
agent.hidden_size: tag(log, range(64, 513))                # 256
