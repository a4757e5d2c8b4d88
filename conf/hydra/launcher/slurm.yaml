# hydra/launcher=slurm: each job of a multirun is a task of a SLURM job array, submitted by
# submitit (every key of hydra-submitit-launcher's SlurmQueueConf can be set here); a job with
# mpi.ranks=N gets N tasks on one node (docs/cluster.md).
defaults:
  - submitit_slurm

_target_: hydra_plugins.octosweep_slurm_launcher.launcher.SlurmLauncher
# null: the cluster's default partition.
partition: null
# The time limit of each job, in minutes.
timeout_min: 240
# CPUs of each MPI rank (torch_threads=1 trains on one).
cpus_per_task: 1
# Memory of each job, in GB; null: the cluster's default (often a share per CPU).
mem_gb: null
array_parallelism: 64  # jobs at once (the array's %N)
account: null  # account and QoS; null: the user's defaults
qos: null
# Any other sbatch option, e.g. {"mail-type": "END", "exclusive": true}.
additional_parameters: {}
# SLURM signals a job this long before its time limit; submitit then requeues it, and the
# run resumes from its last complete epoch. Up to max_num_timeout requeues after time-outs
# (preemptions always requeue).
signal_delay_s: 120
max_num_timeout: 3
# submitit's scripts, pickles and logs of each job.
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
# The jobs' name in squeue.
name: octosweep
