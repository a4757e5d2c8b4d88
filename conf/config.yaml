# One training run. `python -m octosweep` trains it; `-m` makes a multirun over the groups
# and keys below; `+experiment=quick` (or thesis, ...) applies a preset.
defaults:
  - schema
  - task: random_direction
  - agent: her_ddpg
  - _self_

name: default
seed: 0
epochs: 10
reward_type: sparse        # sparse | dense
observation_type: continuous  # continuous | discrete
goal_frame: absolute       # thesis | relative | absolute
backend: compiled          # compiled | octomap
torch_threads: 1
evaluate: true
progress_bar: null         # null: a bar in single runs, none in multiruns

protocol:
  n_cycles: 50
  rollouts_per_cycle: 2
  n_batches: 40
  batch_size: 256
  n_test_rollouts: 10

objective:
  name: last5_mean         # last5_mean | auc | time_to_threshold
  threshold: 0.9

mpi:
  ranks: 1
  grad_reduce: mean        # mean | sum (sum = OpenAI baselines)
  check_every: 1000

trial:
  storage: null
  study_name: null
  number: null

hydra:
  job:
    chdir: false
    config:
      override_dirname:
        # Keys that do not change what is trained stay out of the run directory's name, so
        # the same run started again (or by another launcher) finds its directory and resumes.
        exclude_keys: [trial.storage, trial.study_name, trial.number, mpi.ranks, mpi.check_every,
                       progress_bar, hydra.launcher, hydra/launcher, hydra/sweeper, experiment, name]
  run:
    dir: outputs/${name}/${task.name}/${run_dir_name:${hydra:job.override_dirname}}
  sweep:
    dir: multirun/${name}
    subdir: ${task.name}/${run_dir_name:${hydra:job.override_dirname}}
