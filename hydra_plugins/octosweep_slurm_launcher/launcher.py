"""``hydra/launcher=slurm`` and ``slurm_local``: hydra-submitit-launcher with octosweep's jobs.

The presets in ``conf/hydra/launcher/`` name these classes; their settings are the plugin's
(``SlurmQueueConf``, ``LocalQueueConf``). The job side is the plugin's own: each job runs
the task function inside submitit's process, in the run directory that Hydra's sweep names
(``hydra.sweep.dir``/``hydra.sweep.subdir``, as with every launcher), and submitit requeues
a job that SLURM signals before its time limit or a preemption. What changes is the launch:

- every job is composed first, and a mistake (two jobs in one run directory, an unknown
  partition, ``nodes`` or ``tasks_per_node`` set) ends with a one-line error before anything
  is submitted; sbatch's own refusal is shortened to its last line;
- a job with ``mpi.ranks=N`` gets N tasks (of ``cpus_per_task`` CPUs) in its allocation, but
  submitit starts one process there, ``srun --ntasks=1`` over all of the job's CPUs: the
  job's front, which spreads the run over N ranks with the mpich wheel's ``mpiexec`` as on
  one machine (``octosweep.mpi_run``), its ranks forked on the job's node
  (``HYDRA_LAUNCHER=fork``: mpiexec's default inside SLURM, ``srun``, would wait for CPUs that
  the job's own step holds). Jobs of different ``mpi.ranks`` go in separate arrays;
- a job that ends without a result (killed, or failed outside the task) is a FAILED
  JobReturn, as with ``hydra/launcher=mpi``, and the other jobs go on.
"""

# No `from __future__ import annotations`: Hydra imports plugin modules outside sys.modules.
import logging
import os
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Sequence

from hydra.core.singleton import Singleton
from hydra.core.utils import JobReturn, JobStatus, filter_overrides, setup_globals
from hydra.errors import CompactHydraException
from omegaconf import OmegaConf

from hydra_plugins.hydra_submitit_launcher import submitit_launcher
from hydra_plugins.hydra_submitit_launcher.config import BaseQueueConf
from hydra_plugins.octosweep_mpi_launcher.launcher import check_distinct_run_dirs, sweep_job
from octosweep.jobs import APP_COMMAND_ENV, MPI_RANKS_KEY, app_command

log = logging.getLogger(__name__)

# mpiexec's bootstrap inside a job (the mpich wheel's Hydra process manager reads it).
MPIEXEC_LAUNCHER_ENV = "HYDRA_LAUNCHER"
# Settings of the executor itself, not of its jobs' resources.
EXECUTOR_KEYS = ("submitit_folder", "max_num_timeout")


class SettingError(CompactHydraException):
    """A launcher setting that no job can run with: Hydra prints its one line, no stack."""


@dataclass
class SweepJob:
    """One job of the multirun as the launcher submits it."""

    idx: int
    overrides: List[str]
    run_dir: Path
    ranks: int


class OctosweepSubmitit(submitit_launcher.BaseSubmititLauncher):
    """The launch of octosweep's submitit launchers (module docstring); ``_EXECUTOR`` says
    which submitit executor runs the jobs."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and self.hydra_context is not None, "setup() first"
        setup_globals()  # Hydra's resolvers, which the jobs' run directory names use
        self.check_settings()
        jobs = [self._job(initial_job_idx + i, list(o)) for i, o in enumerate(job_overrides)]
        check_distinct_run_dirs(jobs)
        # Where the job's front finds the app again to start its MPI ranks (see __call__).
        self.params.setdefault("app_command", shlex.join(app_command()))
        Path(str(self.config.hydra.sweep.dir)).mkdir(parents=True, exist_ok=True)
        log.info("submitit '%s': %d jobs, sweep dir %s", self._EXECUTOR, len(jobs), self.config.hydra.sweep.dir)
        for job in jobs:
            log.info("\t#%d : %s", job.idx, " ".join(filter_overrides(job.overrides)))
        submitted: Dict[int, Any] = {}
        for ranks in sorted({job.ranks for job in jobs}):  # one array per allocation size
            group = [job for job in jobs if job.ranks == ranks]
            for job, handle in zip(group, self._submit(group, ranks), strict=True):
                submitted[job.idx] = handle
        return [self._result(job, submitted[job.idx]) for job in jobs]

    def check_settings(self) -> None:
        """Settings that no job could run with; raises SettingError naming the setting."""
        if self.params.get("tasks_per_node", 1) != 1:
            raise SettingError(
                f"hydra.launcher.tasks_per_node={self.params['tasks_per_node']}: leave it at 1; "
                "a job's tasks are its mpi.ranks (set mpi.ranks=N)"
            )
        if self.params.get("nodes", 1) != 1:
            raise SettingError(
                f"hydra.launcher.nodes={self.params['nodes']}: a job runs on one node (its MPI ranks start there)"
            )

    def _job(self, idx: int, overrides: List[str]) -> SweepJob:
        assert self.config is not None and self.hydra_context is not None, "setup() first"
        config, run_dir = sweep_job(self.hydra_context, self.config, overrides, idx)
        ranks = int(OmegaConf.select(config, MPI_RANKS_KEY, default=1))
        if ranks < 1:
            raise SettingError(f"mpi.ranks must be at least 1, got {ranks} (job #{idx})")
        return SweepJob(idx, overrides, run_dir, ranks)

    def _executor_parameters(self, ranks: int) -> Dict[str, Any]:
        """submitit's parameters for jobs of ``ranks`` MPI ranks: the generic ones by their
        own names, the executor's own prefixed with its name (``slurm_partition``)."""
        generic = set(OmegaConf.structured(BaseQueueConf).keys())
        return {
            key if key in generic else f"{self._EXECUTOR}_{key}": value
            for key, value in self.params.items()
            if key not in (*EXECUTOR_KEYS, "app_command")
        }

    def _submit(self, jobs: List[SweepJob], ranks: int) -> List[Any]:
        import submitit  # late: Hydra imports every plugin at start

        executor = submitit.AutoExecutor(
            cluster=self._EXECUTOR,
            folder=self.params["submitit_folder"],
            **{f"{self._EXECUTOR}_max_num_timeout": self.params.get("max_num_timeout", 0)},
        )
        executor.update_parameters(**self._executor_parameters(ranks))
        state = Singleton.get_state()
        args = [(job.overrides, "hydra.sweep.dir", job.idx, f"job_id_for_{job.idx}", state) for job in jobs]
        try:
            return executor.map_array(self, *zip(*args, strict=True))
        except submitit.core.utils.FailedJobError as error:  # sbatch refused: its message, one line
            lines = [line.strip() for line in str(error).splitlines() if line.strip()]
            said = [line for line in lines if line.startswith("sbatch:")] or lines[-1:] or [repr(error)]
            raise SettingError(f"hydra.launcher: sbatch refused the jobs ({said[0]})") from None

    def _result(self, job: SweepJob, handle: Any) -> JobReturn:
        """The job's JobReturn (its first task's: the other tasks are its MPI ranks), or a
        FAILED one when it ended without a result."""
        import submitit

        try:
            return handle.task(0).result()
        except submitit.core.utils.UncompletedJobError as error:
            ret = JobReturn(overrides=job.overrides, status=JobStatus.FAILED, working_dir=str(job.run_dir))
            last = [line for line in str(error).splitlines() if line.strip()][-1:] or ["no output"]
            ret.return_value = RuntimeError(
                f"job #{job.idx} ({handle.job_id}) ended without a result: {last[0]} (see {handle.paths.stdout})"
            )
            log.error("#%d FAILED: %s", job.idx, ret._return_value)
            return ret

    def __call__(self, *args: Any, **kwargs: Any) -> JobReturn:
        """In the job: what the app's own start would have done, then the plugin's job."""
        from octosweep.config import register_schema

        register_schema()  # the run_dir_name resolver that the sweep's subdir uses
        os.environ.setdefault(APP_COMMAND_ENV, self.params.get("app_command", ""))
        os.environ.setdefault(MPIEXEC_LAUNCHER_ENV, "fork")
        return super().__call__(*args, **kwargs)


class SlurmLauncher(OctosweepSubmitit, submitit_launcher.SlurmLauncher):
    """``hydra/launcher=slurm``: each job a task of a SLURM job array."""

    def check_settings(self) -> None:
        super().check_settings()
        if shutil.which("sbatch") is None:
            raise SettingError(
                "hydra/launcher=slurm needs SLURM's sbatch, not found on PATH "
                "(hydra/launcher=slurm_local runs the same jobs on this machine)"
            )
        partition = self.params.get("partition")
        if partition:
            known = partitions()
            if partition not in known:
                raise SettingError(
                    f"hydra.launcher.partition={partition}: no such partition on this cluster "
                    f"(sinfo lists {', '.join(known) or 'none'})"
                )

    def _executor_parameters(self, ranks: int) -> Dict[str, Any]:
        params = super()._executor_parameters(ranks)
        if ranks > 1:
            cpus = int(self.params.get("cpus_per_task") or 1)
            params["tasks_per_node"] = ranks
            # One process, the job's front, with every CPU of the job's tasks: its ranks are forks.
            params["slurm_srun_args"] = ["--ntasks=1", f"--cpus-per-task={ranks * cpus}"]
        return params


class LocalLauncher(OctosweepSubmitit, submitit_launcher.LocalLauncher):
    """``hydra/launcher=slurm_local``: the same jobs as local processes (submitit's local
    executor), for a machine without SLURM; a job's ranks start as with the other launchers."""


def partitions() -> List[str]:
    """The partitions ``sinfo`` lists (the default one without its ``*``)."""
    proc = subprocess.run(
        ["sinfo", "--noheader", "--format=%P"], capture_output=True, text=True, timeout=60, check=False
    )
    if proc.returncode != 0:
        raise SettingError(f"hydra/launcher=slurm: sinfo failed: {proc.stderr.strip().splitlines()[-1:]}")
    return sorted({line.strip().rstrip("*") for line in proc.stdout.splitlines() if line.strip()})
