# @package _global_
# The main search: what solves WallFar and Office fastest in CPU seconds, from her_ddpg's
# values (search/space/around_her_ddpg.yaml), nothing queued. A trial runs on both tasks x
# tuning seeds 1000-1002 and is as good as its worse task; Hyperband and two floors prune on
# CPU seconds; the incumbent is judged on test seeds 2000-2009 beside her_ddpg and her_fast.
# Evidence for each setting: docs/results/solve_hard/NOTES.md.
#   python -m octosweep -m +search=solve_hard
#   python -m benchmarks.tuners --search solve_hard --tuners tpe_hyperband --root multirun/solve_hard --page docs/results/solve_hard
defaults:
  - space: around_her_ddpg
  - override /task: wall_far
  - override /hydra/sweeper: optuna
  - override /hydra/launcher: local

name: solve_hard
goal_frame: absolute
epochs: 1000      # the CPU budget ends a run first
protocol:
  # Every trial tested after each 400 updates (her_ddpg's 10 cycles of 40), whatever n_batches it drew.
  epoch_updates: 400
stop:
  threshold: 0.9
  patience: 2     # WallFar's test success flips 0 / 1 before it settles
  max_cost: 300   # CPU seconds a run
  beat_best: 1.5
objective:
  name: projected_time_to_solve
  unit: cpu_s

hydra:
  launcher:
    max_parallel: 6   # a trial's runs together, on 2 cores
  sweeper:
    study_name: ${name}
    n_trials: 500     # max_cpu_s ends the study first
    max_cpu_s: 11000  # under 2 hours of wall time here, its last trial included
    n_jobs: 1
    seeds_per_trial: 3
    variants: [task=wall_far, task=office]
    aggregate: mean   # an unsolved run weighs on its trial: the target is every seed solved
    variant_aggregate: min  # and every task: a trial is as good as its worse task
    direction: maximize
    sampler:
      name: tpe
      seed: 0
      n_startup_trials: 10
      # Random draws keep a choice at the config's (her_ddpg's) value 3 times in 4; numbers uniform.
      prior_width: null
      prior_choice: 0.75
    pruner:
      name: hyperband
      step_unit: cpu_s
      step_size: 10
      min_resource: 3     # 30 CPU seconds a run, then 90, then 270
      max_resource: 30
      reduction_factor: 3
      # No test success at all by 120 CPU seconds a run, or on either task by 180: cut.
      floor: 0.0
      floor_step: 12
      variant_floor_step: 18
    validation:
      test_seeds: [2000, 2001, 2002, 2003, 2004, 2005, 2006, 2007, 2008, 2009]
      baselines:
        her_ddpg: [agent=her_ddpg]
        her_fast: [agent=her_fast]
      # Room for her_ddpg to solve, no cut relative to the search's best.
      overrides: [stop.max_cost=1000, stop.beat_best=null]
      baselines_dir: multirun/solve_hard_baselines
      max_parallel: 2
