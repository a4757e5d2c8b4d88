"""One training run on ``mpi.ranks`` MPI ranks: ``python -m octosweep mpi.ranks=N ...``.

The Hydra job started by the user (the *front*) does not train: :func:`maybe_relaunch` starts
``mpiexec -n N python -m mpi4py -m octosweep <the same overrides>`` in the job's own run
directory, streams the ranks' output through, and waits. The ranks are single runs of the
same app, inside an MPI world, so they train (rank 0 writes the run directory) and the front
then reads the finished run's result like any other.

Faults end the whole job within seconds: a rank whose task raises prints
``rank K failed: <error>`` and calls ``MPI_Abort`` (:class:`RankGuard`), and ``mpiexec``
kills the other ranks; ``python -m mpi4py`` does the same for errors outside the task. The
front then raises an error naming the rank. A user's mistake that a rank reports in the
app's one line (``octosweep: error: <message>``, a bad checkpoint say, then exit 2) is
held back from the ranks' output, with MPICH's abort notices, and the front raises it as
the ``ValueError`` it was, which the app reports as the same one line. The run directory
keeps its last checkpoint, so the same command resumes it.

Preemption: the front passes SIGTERM, SIGUSR1 and SIGUSR2 on to the ranks as SIGUSR1, which
mpich's ``mpiexec`` (hydra) forwards to every rank (it forwards SIGTERM too, but dies of
SIGUSR2, having no handler for it; so it starts with SIGUSR2 ignored, and lives through a
scheduler that signals every process of the job). The ranks checkpoint at the same cycle
boundary and exit with ``REQUEUE_EXIT_CODE``; the front then ends the same way
(``PreemptionGuard.end_preempted``: submitit's handler where it had one, else that code).
mpiexec also gets that SIGUSR1 when the front dies (Linux's parent-death signal: a front
killed outright, by SIGKILL, or as the child of a sweep that was), so the ranks checkpoint
and end then too; and mpich's proxies end the ranks when mpiexec itself is killed.

This module does not import torch, so the front stays light and Hydra's callback is cheap.
"""

from __future__ import annotations

import logging
import os
import re
import shlex
import signal
import subprocess
import sys
import traceback
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hydra.core.hydra_config import HydraConfig
from hydra.core.utils import JobReturn, JobStatus
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from octosweep.jobs import app_command, callback_override, child_overrides
from octosweep.preemption import REQUEUE_EXIT_CODE, PreemptionGuard, die_with_parent

if TYPE_CHECKING:
    from mpi4py import MPI

log = logging.getLogger(__name__)

MPIEXEC = Path(sys.executable).parent / "mpiexec"
# Extra mpiexec options (e.g. "-f hosts -ppn 8" to spread the ranks over machines).
MPIEXEC_ARGS_ENV = "OCTOSWEEP_MPIEXEC_ARGS"
FAILURE_LINE = re.compile(r"^rank (\d+) failed: (.*)$", re.MULTILINE)
# The ranks print "rank K failed" last, so the end of their output is enough to find it.
OUTPUT_TAIL_BYTES = 64 * 1024
# How the app (octosweep/__main__.py) reports a user's mistake on a rank, in one line, before
# it exits with 2; and how MPICH then says that the rank aborted the job.
APP_ERROR_PREFIX = b"octosweep: error: "
MPI_ABORT_PREFIX = b"Abort("


def world() -> MPI.Intracomm:
    """``MPI.COMM_WORLD``, a world of one outside mpiexec (imported late: it initialises MPI)."""
    from mpi4py import MPI

    return MPI.COMM_WORLD


def maybe_relaunch(cfg: DictConfig) -> bool:
    """Run this job on ``cfg.mpi.ranks`` ranks; False when this process should train itself.

    True means the ranks finished the run in this job's run directory. Raises
    ``RuntimeError`` naming the rank(s) that failed, or the ``ValueError`` (a user's mistake,
    one line) that a rank reported.
    """
    ranks = int(cfg.mpi.ranks)
    if ranks < 1:
        raise ValueError(f"mpi.ranks must be at least 1, got {ranks}")
    size = world().Get_size()
    if size > 1:  # this process is one of the ranks
        if ranks not in (1, size):
            raise ValueError(f"mpi.ranks={ranks} but this job was started on {size} MPI ranks")
        return False
    if ranks == 1:
        return False
    hydra = HydraConfig.get()
    overrides = child_overrides(hydra.overrides.task, hydra.overrides.hydra, hydra.runtime.output_dir)
    command = mpiexec_command(
        ranks,
        [*app_command(), *overrides, "hydra.output_subdir=null", callback_override("octosweep_rank_guard", RankGuard)],
    )
    log.info("training on %d MPI ranks: %s", ranks, shlex.join(command))
    run_ranks(command, ranks)
    return True


def mpiexec_command(ranks: int, python_args: list[str]) -> list[str]:
    """``mpiexec -n ranks [$OCTOSWEEP_MPIEXEC_ARGS] python -m mpi4py python_args``."""
    if not MPIEXEC.exists():
        raise FileNotFoundError(f"{MPIEXEC} not found: install the mpich wheel into this venv")
    extra = shlex.split(os.environ.get(MPIEXEC_ARGS_ENV, ""))
    return [str(MPIEXEC), "-n", str(ranks), *extra, sys.executable, "-m", "mpi4py", *python_args]


def _ignore_sigusr2() -> None:
    signal.signal(signal.SIGUSR2, signal.SIG_IGN)  # inherited through exec; the ranks set their own


def run_ranks(command: list[str], ranks: int) -> None:
    """Run ``command`` (an mpiexec line), passing its output through; raise if it fails, or
    end as preempted (:mod:`octosweep.preemption`) when the ranks did."""
    tail: deque[bytes] = deque()
    size = 0
    procs: list[subprocess.Popen] = []
    relay = HeldLines((APP_ERROR_PREFIX, MPI_ABORT_PREFIX))

    def forward(signum: int) -> None:
        for proc in procs:  # none yet: the guard's flag is passed on once mpiexec runs
            proc.send_signal(signal.SIGUSR1)

    with PreemptionGuard(on_signal=forward) as guard:
        # SIGUSR1 when this process dies: the ranks checkpoint and end, as on forward().
        preexec = die_with_parent(signal.SIGUSR1, then=_ignore_sigusr2)
        proc = subprocess.Popen(command, stderr=subprocess.PIPE, preexec_fn=preexec)
        procs.append(proc)
        if guard.requested:
            forward(signal.SIGUSR1)
        assert proc.stderr is not None  # stderr=PIPE
        try:
            # Raw chunks, not lines: progress bars redraw with carriage returns.
            while chunk := os.read(proc.stderr.fileno(), 65536):
                _stderr_write(relay.feed(chunk))
                tail.append(chunk)
                size += len(chunk)
                while size - len(tail[0]) > OUTPUT_TAIL_BYTES:
                    size -= len(tail.popleft())
            code = proc.wait()
        except BaseException:
            proc.terminate()  # mpiexec passes the signal on to every rank
            proc.wait()
            _stderr_write(relay.end())
            raise
        held = relay.end()
        errors = [line[len(APP_ERROR_PREFIX) :] for line in held.splitlines() if line.startswith(APP_ERROR_PREFIX)]
        if code != 0 and errors:  # a user's mistake, one line: the app reports it again, as its own
            raise ValueError(errors[0].decode(errors="replace").strip())
        _stderr_write(held)
        if code == REQUEUE_EXIT_CODE:  # the ranks checkpointed on a preemption signal
            log.warning("the ranks checkpointed on a preemption signal; the same command resumes the run")
            guard.end_preempted()
    if code == 0:
        return
    failures = FAILURE_LINE.findall(b"".join(tail).decode(errors="replace"))
    if failures:
        detail = "; ".join(f"rank {rank} failed: {error}" for rank, error in failures)
    else:
        detail = "no rank reported an error (killed, or crashed outside Python?); see the output above"
    raise RuntimeError(f"{detail} (mpiexec -n {ranks} exited with {code})")


class HeldLines:
    """Passes a stream through as it comes, except whole lines that start with one of
    ``prefixes``: those are held back, for the caller to write or drop at the end (:meth:`end`).

    Lines end at a newline or a carriage return (a progress bar's redraw), so a line that
    cannot be held is passed on at once, even before it ends.
    """

    def __init__(self, prefixes: tuple[bytes, ...]) -> None:
        self.prefixes = prefixes
        self._held: list[bytes] = []
        self._start = b""  # the start of the line now coming, while it might still be held
        self._passing = False  # the line now coming is passed on

    def feed(self, chunk: bytes) -> bytes:
        """What of ``chunk`` to pass on now."""
        out = []
        for piece in re.split(rb"(?<=[\r\n])", chunk):
            if not piece:
                continue
            ended = piece.endswith((b"\n", b"\r"))
            if self._passing:
                out.append(piece)
                self._passing = not ended
                continue
            line = self._start + piece
            self._start = b""
            if line.startswith(self.prefixes):
                if ended:
                    self._held.append(line)
                else:
                    self._start = line
            elif not ended and any(prefix.startswith(line) for prefix in self.prefixes):
                self._start = line  # too short yet to tell
            else:
                out.append(line)
                self._passing = not ended
        return b"".join(out)

    def end(self) -> bytes:
        """The stream ended: what was held back (a line cut short included), in order."""
        if self._start:
            self._held.append(self._start + b"\n")  # a last line without its newline
        held, self._held, self._start, self._passing = b"".join(self._held), [], b"", False
        return held


def _stderr_write(chunk: bytes) -> None:
    if not chunk:
        return
    out = getattr(sys.stderr, "buffer", None)
    if out is not None:
        out.write(chunk)
    else:  # a replaced stderr (pytest's capture) takes text
        sys.stderr.write(chunk.decode(errors="replace"))
    sys.stderr.flush()


class RankGuard(Callback):
    """Hydra callback of every rank of a relaunched job (added by :func:`maybe_relaunch`).

    Hydra catches the task's exceptions, so an excepthook would never see them; this sees
    the failed JobReturn instead, reports it and aborts the world before the other ranks
    can block in a collective that this rank will never join.
    """

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        if world().Get_rank() > 0:
            # Only rank 0 writes the run directory; Hydra opened its job log on every rank.
            # The other ranks log warnings only: rank 0's progress lines are the job's.
            root = logging.getLogger()
            root.setLevel(logging.WARNING)
            for handler in [h for h in root.handlers if isinstance(h, logging.FileHandler)]:
                root.removeHandler(handler)
                handler.close()

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        if job_return.status is not JobStatus.FAILED:
            return
        comm = world()
        error = job_return._return_value  # the property would re-raise it
        traceback.print_exception(error)
        print(f"rank {comm.Get_rank()} failed: {type(error).__name__}: {error}", file=sys.stderr, flush=True)
        # A rank that checkpointed on a preemption signal ends with the requeue code, whoever
        # (Hydra, in some versions) turned its exit into a failed job.
        requeue = isinstance(error, SystemExit) and error.code == REQUEUE_EXIT_CODE
        comm.Abort(REQUEUE_EXIT_CODE if requeue else 1)
