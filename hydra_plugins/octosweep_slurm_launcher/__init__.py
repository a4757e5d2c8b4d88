"""Hydra launchers ``hydra/launcher=slurm`` and ``slurm_local``: the jobs of a multirun as
SLURM jobs (or local processes) through submitit, with octosweep's run directories, MPI
ranks per job and checks before anything is submitted. See docs/cluster.md.
"""
