"""``hydra/launcher=mpi``: each job of a multirun is a child process, ``max_parallel`` at once.

A child is ``python -m <app> <job overrides> hydra.run.dir=<job dir>``, an ordinary single
run of the app; when its ``mpi.ranks`` is above 1 the app spreads it over MPI ranks itself
(``octosweep.mpi_run``; see docs/mpi.md). The child writes its JobReturn next to its run
directory (:class:`SaveJobReturn`), so return values and exceptions, ``optuna.TrialPruned``
included, reach the sweeper unchanged. A failed job is a FAILED JobReturn; the other jobs go
on. A child that leaves none fails with one line: its exit code and its output's last line.

A preemption signal to the sweep (SIGTERM, SIGUSR1, SIGUSR2: ``kill``, a scheduler) is passed
on to the jobs running then, which checkpoint and end as a preempted run does; no job starts
after it, and the sweep exits with the requeue code (75). The same command resumes it.

A job that exits with the requeue code while the sweep was not signalled (it alone was
preempted) is started again, and resumes from its checkpoint, up to ``max_requeues`` times;
then it is a FAILED job. A sweep that is killed outright takes its jobs with it: each child
gets SIGTERM when the sweep dies (Linux's parent-death signal), checkpoints and ends.
"""

# No `from __future__ import annotations`: Hydra imports plugin modules outside sys.modules,
# where dataclasses cannot resolve string annotations.
import logging
import os
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional, Sequence

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus, configure_log, filter_overrides, setup_globals
from hydra.errors import CompactHydraException
from hydra.plugins.launcher import Launcher
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf, open_dict

from octosweep.jobs import (
    JOB_RETURN_CALLBACK,
    MPI_RANKS_KEY,
    RETURN_FILE,
    SaveJobReturn,
    app_command,
    callback_override,
    child_overrides,
    load_job_return,
)
from octosweep.preemption import REQUEUE_EXIT_CODE, PreemptionGuard, die_with_parent

log = logging.getLogger(__name__)

OUTPUT_FILE = Path(".launcher") / "output.log"


@dataclass
class MpiLauncherConf:
    _target_: str = "hydra_plugins.octosweep_mpi_launcher.launcher.MpiLauncher"
    # Jobs running at once. Cores used = max_parallel * ranks.
    max_parallel: int = 1
    # MPI ranks per job, passed to every job as mpi.ranks=N; null keeps each job's mpi.ranks.
    ranks: Optional[int] = None
    # The app's module (python -m <app_module>); null: the module or script this multirun runs.
    app_module: Optional[str] = None
    # Times a job that exits with the requeue code (75: preempted, checkpointed) while the
    # sweep itself was not signalled is started again; past them it is a failed job.
    max_requeues: int = 3


ConfigStore.instance().store(group="hydra/launcher", name="mpi", node=MpiLauncherConf)


class JobFailed(CompactHydraException, RuntimeError):
    """A job that ended without a result, for the reason the launcher gives in one line (Hydra
    prints this exception's message alone where it would print a traceback for another)."""


def _outcome(ret: JobReturn) -> str:
    """How a job ended, for its log line: its status, or PRUNED where the app raised Optuna's
    TrialPruned (Hydra's status for that is FAILED, like any exception's)."""
    error = ret._return_value if ret.status == JobStatus.FAILED else None
    return "PRUNED" if type(error).__name__ == "TrialPruned" else ret.status.name


@dataclass
class ChildJob:
    """One job of the multirun: its number, overrides, run directory and command line."""

    idx: int
    overrides: list[str]
    run_dir: Path
    command: list[str]
    ranks: int
    max_requeues: int = 0

    def run(self, children: "Children") -> JobReturn:
        """Run the child to its end, again while it exits preempted on its own (up to
        ``max_requeues`` times); its JobReturn, or a FAILED one if it left none (or if the
        sweep was stopped before it started)."""
        failed = JobReturn(overrides=self.overrides, status=JobStatus.FAILED, working_dir=str(self.run_dir))
        if children.stopped:
            failed.return_value = JobFailed(f"job #{self.idx} not started: the sweep was stopped")
            return failed
        output = self.run_dir / OUTPUT_FILE
        output.parent.mkdir(parents=True, exist_ok=True)
        start = time.monotonic()
        requeues = 0
        with output.open("wb") as out:  # every start of the job appends to it
            while True:
                (self.run_dir / RETURN_FILE).unlink(missing_ok=True)  # a stale one from a previous start
                code = children.run(self.command, out)
                # Exit 75 with the sweep signalled: the sweep ends (requeued itself), not the job.
                stopped = children.stopped
                if code != REQUEUE_EXIT_CODE or stopped or requeues == self.max_requeues:
                    break
                requeues += 1
                log.warning(
                    "#%d was preempted (exit %d): starting it again (requeue %d of at most %d)",
                    self.idx,
                    code,
                    requeues,
                    self.max_requeues,
                )
        ret = load_job_return(self.run_dir / RETURN_FILE)
        if ret is None:  # the child died before Hydra finished the job (or failed to start)
            ret = failed
            ret.return_value = JobFailed(self._no_result(code, requeues, stopped, output))
        log.info("#%d %s in %.0f s (%s)", self.idx, _outcome(ret), time.monotonic() - start, output)
        return ret

    def _no_result(self, code: Optional[int], requeues: int, stopped: bool, output: Path) -> str:
        """One line: why job ``idx`` ended without a JobReturn."""
        if code is None:
            return f"job #{self.idx} not started again: the sweep was stopped"
        if code == REQUEUE_EXIT_CODE and stopped:
            return f"job #{self.idx} checkpointed on the sweep's signal (exit {code}); run the sweep again to resume it"
        if code == REQUEUE_EXIT_CODE:
            return (
                f"job #{self.idx} was preempted (exit {code}) {requeues + 1} times, more than "
                f"hydra.launcher.max_requeues={self.max_requeues}; run the sweep again to resume it from its checkpoint"
            )
        return f"job #{self.idx} exited with {code} without a result: {_last_line(output)} (see {output})"


class Children:
    """The child processes running now, so that a preemption signal to the sweep reaches them;
    once one came (``stopped``), no child starts."""

    def __init__(self) -> None:
        self.stopped = False
        self._running: set[subprocess.Popen] = set()
        # The handler runs on the main thread, which otherwise never takes it: no deadlock.
        self._lock = threading.Lock()

    def run(self, command: list[str], out: Any) -> Optional[int]:
        """Run ``command`` to its end (None: not started, the sweep was stopped)."""
        with self._lock:
            if self.stopped:
                return None
            # A thread of the pool starts the child and waits for it, so the parent-death
            # signal comes when the sweep dies, not before.
            proc = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, preexec_fn=die_with_parent())
            self._running.add(proc)
        try:
            return proc.wait()
        finally:
            with self._lock:
                self._running.discard(proc)

    def pass_on(self, signum: int) -> None:
        """The sweep got ``signum``: pass it on to every running child, start no other."""
        with self._lock:
            self.stopped = True
            for proc in self._running:
                proc.send_signal(signum)


def sweep_job(
    hydra_context: HydraContext, config: DictConfig, overrides: list[str], idx: int
) -> tuple[DictConfig, Path]:
    """Job ``idx``'s composed config and its run directory, resolved as Hydra's sweep would
    (``hydra.sweep.dir``/``hydra.sweep.subdir``); every launcher of octosweep's names it so."""
    job_config = hydra_context.config_loader.load_sweep_config(config, overrides)
    with open_dict(job_config):
        job_config.hydra.job.id = idx
        job_config.hydra.job.num = idx
    # ${hydra:...} in the sweep dir resolves against the job's own Hydra config.
    previous = HydraConfig.instance().cfg
    HydraConfig.instance().set_config(job_config)
    try:
        run_dir = Path(job_config.hydra.sweep.dir, str(job_config.hydra.sweep.subdir)).resolve()
    finally:
        HydraConfig.instance().cfg = previous
    return job_config, run_dir


def _last_line(path: Path) -> str:
    """The last line of the file at ``path`` with text on it (a child's error line)."""
    with path.open("rb") as f:
        f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
        lines = [line.strip() for line in f.read().decode(errors="replace").splitlines() if line.strip()]
    return lines[-1] if lines else "no output"


def check_distinct_run_dirs(jobs: Sequence[Any]) -> None:
    """Two jobs in one directory would run at once and overwrite each other's files (``jobs``:
    anything with ``idx`` and ``run_dir``)."""
    seen: dict[Path, int] = {}
    for job in jobs:
        if job.run_dir in seen:
            raise ValueError(
                f"jobs #{seen[job.run_dir]} and #{job.idx} would share the run directory {job.run_dir}: "
                "they differ only in keys left out of its name (hydra.job.config.override_dirname.exclude_keys)"
            )
        seen[job.run_dir] = job.idx


class MpiLauncher(Launcher):
    def __init__(
        self,
        max_parallel: int = 1,
        ranks: Optional[int] = None,
        app_module: Optional[str] = None,
        max_requeues: int = 3,
    ) -> None:
        if max_parallel < 1:
            raise ValueError(f"hydra.launcher.max_parallel must be at least 1, got {max_parallel}")
        if ranks is not None and ranks < 1:
            raise ValueError(f"hydra.launcher.ranks must be at least 1 (or null), got {ranks}")
        if max_requeues < 0:
            raise ValueError(f"hydra.launcher.max_requeues must be at least 0, got {max_requeues}")
        self.max_parallel = max_parallel
        self.max_requeues = max_requeues
        self.ranks = ranks
        self.app_module = app_module
        self.config: Optional[DictConfig] = None
        self.hydra_context: Optional[HydraContext] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        # The task function is not called here: each child process runs it.
        self.config = config
        self.hydra_context = hydra_context

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        assert self.config is not None and self.hydra_context is not None, "setup() first"
        setup_globals()
        configure_log(self.config.hydra.hydra_logging, self.config.hydra.verbose)
        jobs = [self._job(initial_job_idx + i, list(o)) for i, o in enumerate(job_overrides)]
        check_distinct_run_dirs(jobs)
        cores = os.cpu_count() or 1
        widest = max((j.ranks for j in jobs), default=1) * min(self.max_parallel, len(jobs))
        log.info(
            "launching %d jobs, %d at a time, up to %d ranks on %d cores", len(jobs), self.max_parallel, widest, cores
        )
        if widest > cores:
            log.warning("up to %d ranks on %d cores: the jobs will be slower than they would alone", widest, cores)
        for job in jobs:
            log.info("\t#%d : %s", job.idx, " ".join(filter_overrides(job.overrides)))
        children = Children()
        with PreemptionGuard(on_signal=children.pass_on) as guard:
            # Threads only wait on child processes, so a thread per running job is enough.
            with ThreadPoolExecutor(max_workers=self.max_parallel) as pool:
                returns = list(pool.map(lambda job: job.run(children), jobs))
            if guard.requested:
                log.warning("stopped by signal %d: the running jobs checkpointed; run again to resume", guard.signum)
                guard.end_preempted()
        return returns

    def _job(self, idx: int, overrides: list[str]) -> ChildJob:
        """The child of job ``idx``: its run directory resolved as Hydra's sweep would."""
        assert self.config is not None and self.hydra_context is not None, "setup() first"
        if self.ranks is not None:
            overrides = [*overrides, f"{MPI_RANKS_KEY}={self.ranks}"]
        config, run_dir = sweep_job(self.hydra_context, self.config, overrides, idx)
        args = child_overrides(overrides, self.config.hydra.overrides.hydra, run_dir)
        command = [
            sys.executable,
            *app_command(self.app_module),
            *args,
            f"hydra.job.num={idx}",
            callback_override(JOB_RETURN_CALLBACK, SaveJobReturn),
        ]
        ranks = int(OmegaConf.select(config, MPI_RANKS_KEY, default=1))
        return ChildJob(idx, overrides, run_dir, command, ranks, self.max_requeues)
