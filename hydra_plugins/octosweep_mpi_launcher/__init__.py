"""Hydra launcher ``hydra/launcher=mpi``: every job of a multirun in its own process.

Each job runs as ``python -m <app> <its overrides> hydra.run.dir=<its dir>``; a job whose
``mpi.ranks`` is above 1 then spreads itself over that many MPI ranks (``octosweep.mpi_run``).
``max_parallel`` jobs run at once. See docs/mpi.md.
"""
