"""Which processes a test's process started, and whether they still run (read from /proc)."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable, Iterable


def _stat(pid: int) -> tuple[str, int] | None:
    """(state, parent pid) of process ``pid``; None when there is none."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return None
    fields = text.rsplit(")", 1)[1].split()  # after "pid (command)", which may hold spaces
    return fields[0], int(fields[1])


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs: a zombie (ended, not yet reaped) does not."""
    stat = _stat(pid)
    return stat is not None and stat[0] not in ("Z", "X")


def children(pid: int) -> list[int]:
    """The running processes whose parent is ``pid``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            stat = _stat(int(entry.name))
            if stat is not None and stat[1] == pid and stat[0] not in ("Z", "X"):
                found.append(int(entry.name))
    return sorted(found)


def descendants(pid: int) -> list[int]:
    """Every running process below ``pid``: its children, theirs, and so on."""
    found, frontier = [], [pid]
    while frontier:
        below = [child for parent in frontier for child in children(parent)]
        found += below
        frontier = below
    return sorted(found)


def command_line(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")[:-1]
    except (FileNotFoundError, ProcessLookupError):
        return []


def wait_for(condition: Callable[[], object], timeout: float, what: str, poll: float = 0.05) -> object:
    """``condition()`` once it is true; fails after ``timeout`` seconds (a safety net only)."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(poll)
    return value


def wait_gone(pids: Iterable[int], timeout: float) -> None:
    """Wait until none of ``pids`` runs; fails naming those left after ``timeout`` seconds."""
    pids = list(pids)
    deadline = time.monotonic() + timeout
    while left := [pid for pid in pids if alive(pid)]:
        if time.monotonic() > deadline:
            raise AssertionError(f"still running: {[(pid, ' '.join(command_line(pid))[:200]) for pid in left]}")
        time.sleep(0.05)


def kill_all(pids: Iterable[int], signum: int = 9) -> None:
    """Clean up after a failed test: ``signum`` to each of ``pids`` still running."""
    for pid in pids:
        if alive(pid):
            try:
                os.kill(pid, signum)
            except ProcessLookupError:
                pass
