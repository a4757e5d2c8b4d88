# @package _global_
# A search for what solves the hardest tasks fastest: WallFar and Office in the absolute
# frame, each trial's params on both tasks x 3 seeds (1000-1002), its value the median CPU
# seconds to solve (test success held at 0.9 for 2 epochs) of those 6 runs, within a budget
# of 90 CPU seconds a run and 1.5 x the best trial's time to solve (stop.beat_best). A run
# never solved scores its budget x (2 - final success). Median pruning; 6 random trials,
# then TPE. Study and run dirs in multirun/solve_fast; the same command resumes it.
#   python -m octosweep -m +search=solve_fast
defaults:
  - override /task: wall_far
  - override /hydra/sweeper: optuna
  - override /hydra/launcher: local

name: solve_fast
goal_frame: absolute
# Epochs of 10 cycles; the CPU budget below ends a run long before 100 of them.
epochs: 100
protocol:
  n_cycles: 10
stop:
  threshold: 0.9
  patience: 2     # WallFar's test success flips 0 / 1 before it settles
  max_cost: 90    # CPU seconds (objective.unit)
  beat_best: 1.5
objective:
  name: time_to_solve
  unit: cpu_s     # wall seconds would count whatever else shares this machine

hydra:
  sweeper:
    study_name: ${name}
    n_trials: 16
    n_jobs: 1        # one trial's 6 runs at a time, two runs at once
    seeds_per_trial: 3
    variants: [task=wall_far, task=office]
    aggregate: median
    direction: maximize
    sampler:
      name: tpe
      seed: 0
      n_startup_trials: 6
    pruner:
      name: median
      n_startup_trials: 4
      n_warmup_steps: 5
    # her_ddpg's defaults with smaller networks first: at 3 x 256 its runs cost more than
    # this search's budget (docs/results/short_rollouts/NOTES.md).
    enqueue:
      - &defaults
        agent: her_ddpg
        agent.hidden_size: 64
        agent.n_hidden: 3
        agent.activation: relu
        agent.actor_lr: 0.001
        agent.critic_lr: 0.001
        agent.polyak: 0.95
        agent.gamma: 0.995   # 1 - 1/T on WallFar
        agent.replay_k: 4
        agent.noise_eps: 0.2
        agent.random_eps: 0.3
        agent.action_l2: 1.0
        agent.target_update: cycle
        agent.normalize_obs: true
        agent.clip_target: true
        protocol.rollouts_per_cycle: 2
        protocol.n_batches: 40
        protocol.batch_size: 256
      - {<<: *defaults, agent.hidden_size: 128}
      - {<<: *defaults, agent.hidden_size: 64, agent.n_hidden: 2}
    params:
      # her_ddpg's values in comments.
      agent: choice(her_ddpg, her_td3, her_sac)                 # her_ddpg
      agent.hidden_size: choice(32, 64, 128, 256)              # 256
      agent.n_hidden: range(1, 4)                              # 3
      agent.activation: choice(relu, tanh, elu)                # relu
      agent.actor_lr: tag(log, interval(1e-4, 3e-3))           # 1e-3
      agent.critic_lr: tag(log, interval(1e-4, 3e-3))          # 1e-3
      agent.polyak: interval(0.8, 0.995)                       # 0.95
      agent.gamma: interval(0.9, 0.999)                        # 1 - 1/T
      agent.replay_k: range(1, 9)                              # 4
      agent.noise_eps: interval(0.05, 0.5)                     # 0.2
      agent.random_eps: interval(0.0, 0.4)                     # 0.3
      agent.action_l2: tag(log, interval(0.001, 1.0))          # 1.0
      agent.target_update: choice(cycle, step)                 # cycle (baselines); step = SB3
      agent.normalize_obs: choice(true, false)                 # true
      agent.clip_target: choice(true, false)                   # true
      protocol.rollouts_per_cycle: choice(2, 4, 8, 16)         # 2 (the thesis: 16 workers x 2)
      protocol.n_batches: choice(10, 20, 40, 80)               # 40
      protocol.batch_size: choice(64, 128, 256, 512)           # 256
