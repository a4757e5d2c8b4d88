# @package _global_
# solve_hard's search on a cheap pair, WallNear and EmptyRandomized (her_ddpg solves them in
# about 100 and 25 CPU seconds), sized for `make tune` (20 minutes on 2 cores): the agent and
# the four knobs that moved time to solve most by hand (search/space/few_knobs.yaml), tuning
# seed 1000 on each task, 100 CPU seconds a run, 800 for the study; then the incumbent on test seeds
# 2000-2002 beside her_ddpg and her_fast, 400 CPU seconds a run (too few seeds for a claim:
# give hydra.sweeper.validation.test_seeds=[2000,...,2009] for one).
#   make tune          # python -m octosweep -m +search=solve_cheap, then python -m octosweep.validate
defaults:
  - solve_hard
  - override space: few_knobs
  - override /task: wall_near

name: solve_cheap
stop:
  max_cost: 100

hydra:
  launcher:
    max_parallel: 2   # a trial's two runs together
  sweeper:
    max_cpu_s: 800
    seeds_per_trial: 1   # a trial's two runs: twice the trials of two seeds, in the same 800
    variants: [task=wall_near, task=empty_randomized]
    sampler:
      n_startup_trials: 5
      # Uniform draws, as when its page was made (solve_hard's draw around her_ddpg's values).
      prior_width: null
      prior_choice: null
    params:
      # The agent too (the searched agent.* keys apply on top of its preset).
      agent: choice(her_ddpg, her_td3, her_sac, her_tqc, her_crossq)
    pruner:
      step_size: 5      # 15, then 45 CPU seconds a run
      max_resource: 20
      floor_step: 6     # no success by 30 CPU seconds (her_ddpg solves EmptyRandomized in 25)
    validation:
      test_seeds: [2000, 2001, 2002]
      overrides: [stop.max_cost=400, stop.beat_best=null]
      baselines_dir: multirun/solve_cheap_baselines
