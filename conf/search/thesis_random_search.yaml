# @package _global_
# Random search over the thesis's DDPG + HER hyperparameters (appendix B), the first
# "future work" it names and never ran. Pick the task as usual; the study is named after
# `name`, its SQLite file lies in the sweep dir (multirun/thesis_random_search), and the
# same command run again resumes it:
#   python -m octosweep -m +search=thesis_random_search task=empty_randomized
# Add hydra.sweeper.storage=postgresql+psycopg2://user@host/db to share it between machines.
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/launcher: local

name: thesis_random_search

hydra:
  sweeper:
    study_name: ${name}
    n_trials: 100
    n_jobs: 2
    sampler:
      name: random
      seed: 0
    pruner:
      # Steps are epochs; the first 10 trials and epochs run unpruned.
      name: median
      n_startup_trials: 10
      n_warmup_steps: 10
    params:
      # Thesis values in comments; every range holds them.
      agent.actor_lr: tag(log, interval(1e-5, 1e-2))    # 1e-3
      agent.critic_lr: tag(log, interval(1e-5, 1e-2))   # 1e-3
      agent.polyak: interval(0.8, 0.999)                 # 0.95
      agent.action_l2: tag(log, interval(0.01, 10.0))    # 1.0
      agent.random_eps: interval(0.0, 0.5)               # 0.3
      agent.noise_eps: interval(0.0, 0.5)                # 0.2
      protocol.batch_size: choice(64, 128, 256, 512)     # 256
      protocol.n_batches: range(10, 81, 10)              # 40 (range excludes its stop)
      agent.replay_k: range(0, 9)                        # 4 (0 = no relabelling)
      agent.hidden_size: choice(64, 128, 256, 512)       # 256
      agent.n_hidden: range(1, 5)                        # 3
      # The thesis uses 1 - 1/T: 0.5 on RandomDirection (T = 2), 0.995 on 200-step tasks.
      agent.gamma: interval(0.5, 0.995)
