# hydra/launcher=local: the jobs of a multirun as local processes, max_parallel at once (each
# one an ordinary run of the app, which spreads itself over MPI ranks only when its
# mpi.ranks is above 1). The launcher registered as hydra/launcher=mpi (the old name, kept
# as an alias: hydra_plugins/octosweep_mpi_launcher/launcher.py), with defaults for this
# 2-core machine: two jobs at once, one rank each. Cores used = max_parallel x ranks; on a
# bigger machine set hydra.launcher.max_parallel=<cores> (docs/mpi.md).
defaults:
  - mpi

# Jobs running at once.
max_parallel: 2
# MPI ranks per job, passed to every job as mpi.ranks=N; null keeps each job's mpi.ranks.
ranks: 1
