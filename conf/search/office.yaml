# @package _global_
# `make tune SEARCH=office`: a random search on Office-v0 (the hardest task of thesis_repro,
# docs/results/) in the absolute goal frame, each trial at thesis_repro's two_hours budget
# (15 epochs of 10 cycles), so that the best trial compares with its table. 12 trials, two
# at a time: about 12 minutes on 2 cores.
defaults:
  - override /budget: two_hours
  - override /task: office
  - override /hydra/sweeper: optuna
  - override /hydra/launcher: local

name: tune_office
goal_frame: absolute

hydra:
  sweeper:
    study_name: ${name}
    n_trials: 12
    n_jobs: 2
    sampler:
      name: random
      seed: 0
    pruner:
      name: median
      n_startup_trials: 4
      n_warmup_steps: 5
    params:
      # her_ddpg's values in comments; every range holds them.
      # 1 - 1/T = 0.999 for T = 1000: a horizon far longer than the ~15 steps the path needs.
      agent.gamma: interval(0.9, 0.999)                  # 0.999
      agent.actor_lr: tag(log, interval(1e-4, 3e-3))     # 1e-3
      agent.critic_lr: tag(log, interval(1e-4, 3e-3))    # 1e-3
      agent.action_l2: tag(log, interval(0.01, 1.0))     # 1.0
      agent.polyak: interval(0.8, 0.99)                  # 0.95
      agent.replay_k: range(0, 9)                        # 4
      agent.random_eps: interval(0.0, 0.5)               # 0.3
      agent.noise_eps: interval(0.05, 0.5)               # 0.2
