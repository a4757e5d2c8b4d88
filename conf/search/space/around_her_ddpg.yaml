# @package hydra.sweeper.params
# Every knob that mattered by hand, as factors of about 2 around her_ddpg's values (in
# comments; her_fast's in brackets), on log scales where a factor is what matters. Why these
# ranges: docs/results/solve_hard/NOTES.md.
protocol.rollout_share: tag(log, interval(0.1, 1.0))       # 1 (a whole episode a rollout) [0.2]
protocol.rollouts_per_cycle: tag(log, range(1, 5))         # 2
protocol.n_batches: tag(log, range(20, 81))                # 40
protocol.batch_size: tag(log, range(128, 513))             # 256
agent.hidden_size: tag(log, range(96, 385))                # 256 [128]
agent.n_hidden: range(2, 4)                                # 3
agent.actor_lr: tag(log, interval(5e-4, 2e-3))             # 1e-3
agent.critic_lr: tag(log, interval(5e-4, 2e-3))            # 1e-3
agent.gamma: choice(0.99, 0.995, 0.998, 0.999)             # 1 - 1/T: WallFar 0.995, Office 0.999
agent.polyak: choice(0.9, 0.95, 0.975)                     # 0.95
agent.noise_eps: tag(log, interval(0.1, 0.4))              # 0.2
agent.random_eps: interval(0.15, 0.45)                     # 0.3
agent.action_l2: tag(log, interval(0.25, 4.0))             # 1
agent.replay_k: range(2, 9)                                # 4
agent.n_step: choice(1, 2)                                 # 1
agent.target_update: choice(cycle, step)                   # cycle
agent.normalize_obs: choice(true, false)                   # true
agent.clip_target: choice(true, false)                     # true
