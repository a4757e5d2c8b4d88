# One training run. `python -m octosweep` trains it; `-m` makes a multirun over the groups
# and keys below; `+experiment=quick` (or thesis, ...) applies a preset.
defaults:
  - schema
  - task: random_direction
  - agent: her_ddpg
  # Epochs and cycles (conf/budget/): none by default (the schema's). `budget=long` picks one,
  # with a preset or without; a preset that names one (`override /budget: two_hours`) sets
  # its default, and a preset that sets epochs itself (quick, time_to_solve, the searches
  # quick and solve_fast) keeps them over a budget's: there give epochs=... instead.
  - budget: null
  # An agent preset's settings for one task, where the task needs other values than the
  # preset's (conf/tuned/<agent>_<task>.yaml, as rl-baselines3-zoo keeps hyperparameters per env).
  - optional tuned: ${agent}_${task}
  - _self_

# Every key and its default is the schema's (octosweep/config.py, `Config`: seed, epochs,
# reward_type, observation_type, goal_frame, backend, protocol.*, objective.*, mpi.*, ...),
# written there once. `python -m octosweep --cfg job` prints the composed config.

hydra:
  job:
    chdir: false
    config:
      override_dirname:
        # Keys that do not change what is trained stay out of the run directory's name, so
        # the same run started again (or by another launcher) finds its directory and resumes.
        exclude_keys: [trial.storage, trial.study_name, trial.number, trial.member, mpi.ranks, mpi.check_every,
                       resume.on_bad_checkpoint, resume.on_config_change, progress_bar, logger, transfer, transfer_episodes, hydra.launcher, hydra/launcher, hydra/sweeper, experiment, name]
  run:
    dir: outputs/${name}/${task.name}/${run_dir_name:${hydra:job.override_dirname}}
  sweep:
    dir: multirun/${name}
    subdir: ${task.name}/${run_dir_name:${hydra:job.override_dirname}}
