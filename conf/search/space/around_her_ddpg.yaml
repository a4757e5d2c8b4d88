# @package hydra.sweeper.params
# Every knob that mattered by hand, as factors around her_ddpg's values (in comments), on log
# scales where a factor is what matters. The searches solve_hard and solve_cheap use it.
protocol.rollout_share: tag(log, interval(0.05, 1.0))      # 1 (a whole episode a rollout)
protocol.rollouts_per_cycle: tag(log, range(1, 9))         # 2
protocol.n_batches: tag(log, range(10, 161))               # 40
protocol.batch_size: tag(log, range(64, 1025))             # 256
agent.hidden_size: tag(log, range(64, 513))                # 256
agent.n_hidden: range(2, 5)                                # 3
agent.actor_lr: tag(log, interval(2.5e-4, 4e-3))           # 1e-3
agent.critic_lr: tag(log, interval(2.5e-4, 4e-3))          # 1e-3
agent.gamma: choice(0.98, 0.99, 0.995, 0.998, 0.999)       # 1 - 1/T: WallFar 0.995, Office 0.999
agent.polyak: choice(0.8, 0.9, 0.95, 0.975, 0.99)          # 0.95
agent.noise_eps: tag(log, interval(0.05, 0.8))             # 0.2
agent.random_eps: interval(0.0, 0.6)                       # 0.3
agent.action_l2: tag(log, interval(0.1, 10.0))             # 1
agent.replay_k: range(1, 9)                                # 4
agent.n_step: range(1, 4)                                  # 1
agent.target_update: choice(cycle, step)                   # cycle
agent.normalize_obs: choice(true, false)                   # true
agent.clip_target: choice(true, false)                     # true
