# hydra/launcher=slurm_local: the jobs of hydra/launcher=slurm as local processes, all at
# once (submitit's local executor, LocalQueueConf), for a machine without SLURM: the same
# run directories, checks and job side, without a scheduler.
defaults:
  - submitit_local

_target_: hydra_plugins.octosweep_slurm_launcher.launcher.LocalLauncher
# Each job is killed after this many minutes.
timeout_min: 240
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
