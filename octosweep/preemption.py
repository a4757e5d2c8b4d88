"""Preemption: a run that its scheduler asks to stop checkpoints at the next cycle boundary
and ends so that it is requeued.

SLURM sends SIGTERM when it preempts a job and, with ``--signal=USR1@<seconds>``, SIGUSR1
before the time limit; submitit (behind Hydra's SLURM launcher) asks for SIGUSR2 and installs
its own handler for it, which checkpoints, requeues the job and exits. A
:class:`PreemptionGuard` catches all three while a run trains and only remembers the first:
the trainer asks at every cycle boundary (every rank agreeing, see ``octosweep.app``), saves
the run there, and then :meth:`PreemptionGuard.end_preempted` hands over to the handler that
was installed before ours (submitit's requeues the job), or exits with
:data:`REQUEUE_EXIT_CODE`, which a launcher or batch script reads as "requeue me".

A process that starts runs (the ``hydra/launcher=mpi`` sweep, the front of a multi-rank job)
starts each with :func:`die_with_parent`: if it is killed outright (SIGKILL, the OOM killer),
Linux sends its children a preemption signal, so that they checkpoint and end rather than
train on as orphans that nobody waits for.

Torch-free: the front process of a multi-rank job (``octosweep.mpi_run``) uses it too.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from types import FrameType
from typing import Any, Callable, NoReturn

# EX_TEMPFAIL (sysexits.h): "try again later". A run that exits with it was checkpointed on
# request and resumes exactly where it stopped when started again with the same command.
REQUEUE_EXIT_CODE = 75
PREEMPTION_SIGNALS = (signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2)


class PreemptionGuard:
    """While entered (``with``), catches :data:`PREEMPTION_SIGNALS` and remembers the first.

    ``on_signal(signum)`` runs in the handler on every one of them (the front process of a
    multi-rank job passes them on to its ranks). Outside the main thread Python cannot catch
    signals: there the guard installs nothing and never reports a request.
    """

    def __init__(self, on_signal: Callable[[int], None] | None = None) -> None:
        self.signum: int | None = None
        self._on_signal = on_signal
        self._previous: dict[int, Any] = {}

    @property
    def requested(self) -> bool:
        """True once a preemption signal arrived."""
        return self.signum is not None

    def __enter__(self) -> PreemptionGuard:
        if threading.current_thread() is threading.main_thread():
            for signum in PREEMPTION_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        self.restore()

    def restore(self) -> None:
        """Put back the handlers that were installed before ours."""
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)
        self._previous = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        # Only flags here: the trainer acts at the next cycle boundary, outside the handler.
        if self.signum is None:
            self.signum = signum
        if self._on_signal is not None:
            self._on_signal(signum)

    def end_preempted(self, ignore: tuple[int, ...] = ()) -> NoReturn:
        """End the process after the run was saved: call the Python handler that was there
        before ours for the signal that came (submitit's checkpoints and requeues the job,
        then exits), else (or if it returns) exit with :data:`REQUEUE_EXIT_CODE`.

        ``ignore``: signals that, where nothing but the default action was there before ours,
        are ignored from here to the process's end instead of killing it (an MPI rank's
        SIGUSR1, :func:`octosweep.app.end_preempted`)."""
        signum = self.signum
        previous = self._previous.get(signum) if signum is not None else None
        defaults = [s for s in ignore if self._previous.get(s, signal.SIG_DFL) == signal.SIG_DFL]
        self.restore()
        for late in defaults:
            signal.signal(late, signal.SIG_IGN)
        if signum is not None and callable(previous):
            previous(signum, None)
        raise SystemExit(REQUEUE_EXIT_CODE)


# prctl(2): the signal this process gets when the thread that started it ends.
_PR_SET_PDEATHSIG = 1


def _prctl() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # a libc without prctl
        return None


def die_with_parent(signum: int = signal.SIGTERM, then: Callable[[], None] | None = None) -> Callable[[], None] | None:
    """A ``preexec_fn`` for :class:`subprocess.Popen`: the child gets ``signum`` when its
    parent dies (Linux's parent-death signal, kept through ``exec``), then runs ``then``.
    Elsewhere just ``then``.

    The parent-death signal comes when the *thread* that started the child ends, not only
    the process: start the child from a thread that waits for it (or from the main thread).
    The function only calls what it was handed here, in the child between ``fork`` and
    ``exec``: nothing there takes a lock that another thread of the parent might hold.
    """
    prctl = _prctl()
    if prctl is None:
        return then
    parent = os.getpid()

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, signum, 0, 0, 0)
        if os.getppid() != parent:  # the parent died before the call: no signal will come
            os._exit(128 + signum)
        if then is not None:
            then()

    return preexec
