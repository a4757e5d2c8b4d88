# @package _global_
# A small random search on RandomDirection for `make tune`: 12 trials of 5 short epochs,
# a few minutes on 2 cores, with median pruning after 3 complete trials.
#   python -m octosweep -m +search=quick
defaults:
  - override /hydra/sweeper: optuna
  - override /hydra/launcher: local

name: tune_quick
task:
  eval_episodes: 10
epochs: 5
protocol:
  n_cycles: 10
  n_batches: 20

hydra:
  sweeper:
    study_name: ${name}
    n_trials: 12
    n_jobs: 2        # two trials at a time, one per core
    sampler:
      name: random
      seed: 0
    pruner:
      name: median
      n_startup_trials: 3
      n_warmup_steps: 1
    params:
      agent.actor_lr: tag(log, interval(1e-4, 1e-2))
      agent.critic_lr: tag(log, interval(1e-4, 1e-2))
      agent.random_eps: interval(0.0, 0.5)
      agent.noise_eps: interval(0.0, 0.5)
      agent.hidden_size: choice(64, 128, 256)
      agent.replay_k: range(0, 9)
    # make tune then runs its best trial on test seeds apart from the tuning ones (1000 on)
    # beside the baselines, and writes <sweep dir>/validation/README.md (python -m
    # octosweep.validate). Three seeds keep make tune short: too few for a claim.
    validation:
      test_seeds: [0, 1, 2]
      baselines:
        her_ddpg: [agent=her_ddpg]
        her_fast: [agent=her_fast]
