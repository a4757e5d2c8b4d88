"""One process at a time in a run directory.

:func:`hold` takes an OS lock on ``.lock`` in the directory for as long as a run trains
there, so that the same run started twice (a sweep started again while it still runs, a
job its launcher restarted) stops with a one-line :class:`RunDirInUse` instead of two
processes writing the same files.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
from pathlib import Path
from typing import Iterator


class RunDirInUse(ValueError):
    """Another process holds the run directory: the same run is going on there already."""


@contextlib.contextmanager
def hold(directory: Path) -> Iterator[None]:
    """This process's claim on ``directory`` (made if missing) while it is entered; raises
    :class:`RunDirInUse` naming the holder when another process has it.

    An ``flock`` on ``.lock``: the OS drops it when its process ends, however it ends
    (SIGKILL and a machine's crash included), so no stale lock is ever left behind."""
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / ".lock", "a+") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.seek(0)
            holder = handle.read().strip() or "another process"
            raise RunDirInUse(
                f"{directory} is in use by {holder}: this run is going on already; wait for it, or stop it first"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
        handle.flush()
        try:
            yield
        finally:
            handle.truncate(0)
            fcntl.flock(handle, fcntl.LOCK_UN)
