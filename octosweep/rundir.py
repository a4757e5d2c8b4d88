"""What a run leaves in its directory, written so that a kill at any moment loses at most
what came after its last checkpoint: every file is written atomically (``octosweep.files``).

Layout (see docs/CONTRACTS.md): ``config.yaml``, ``progress.csv``, ``result.json``,
``checkpoints/``, ``episodes.parquet`` + ``evaluation.json``.

Checkpoints. Every rank saves its own state (its replay buffer above all); rank 0's file,
``checkpoints/last.pt``, is written last, once every other rank's file of the same point
(``checkpoints/rank<k>.epoch<e>.cycle<c>.pt``) is complete, so it is what commits a set.
The set before stays (``previous.pt``, and each rank's file of that point), both for a kill
in the middle of a save and for ``resume.on_bad_checkpoint=previous``. Every file records
the point it was taken at and the number of ranks, and a resume checks that they match.

A rank's replay buffer is not in its checkpoint file but in chunk files beside it
(``checkpoints/replay/rank<k>.rows<since>-<until>.pt``, octosweep.replay): a save writes
the chunk of the rows added since the set before (now and then a snapshot of them all)
before the file that lists the chunks its buffer is made of, so that a checkpoint's size
stays that of an epoch's rows as the buffer grows. A rank deletes its chunks that neither
of its two newest committed sets lists.

One process at a time: :meth:`RunDir.hold` takes an OS lock on ``.lock`` in it for as long
as a run trains there, so that the same run started twice (a sweep started again while it
still runs, a job its launcher restarted) stops with a one-line :class:`RunDirInUse` instead
of two processes writing the same files.

A checkpoint in a shared run directory is input that anybody with write access to it could
have changed: it holds tensors and plain values only and is read with
``torch.load(weights_only=True)`` after its zip members' CRCs are checked, and whatever is
wrong with it ends in a one-line :class:`CheckpointError` naming the file.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import pickle
import socket
import zipfile
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np
import pandas as pd
import torch

from octosweep.distributed import Comm, LocalComm
from octosweep.files import atomic_write, write_text
from octosweep.replay import ReplayLog

log = logging.getLogger(__name__)

# Raised with every change to what a checkpoint holds; a file of another format is refused.
CHECKPOINT_FORMAT = 3


@dataclass
class EpochRecord:
    """One row of progress.csv."""

    epoch: int
    env_steps: int
    updates: int
    train_success: float
    test_success: float
    test_mean_return: float
    actor_loss: float
    critic_loss: float
    mean_q: float
    wall_s: float
    # CPU seconds, summed over ranks: the cost of the run alone, where wall seconds also
    # count whatever else the machine was doing.
    cpu_s: float


PROGRESS_COLUMNS = [f.name for f in fields(EpochRecord)]

Point = tuple[int, int]  # (epochs done, cycles done of the next): where a checkpoint was taken
Chunks = list[tuple[int, int]]  # (since, until) of the replay chunks a rank's buffer is made of


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from (truncated, corrupted, tampered with, of
    another format or of another run); the message names the file. A ValueError: the app
    reports it in one line, as a user's mistake."""


def read_checkpoint(path: Path, verify: bool = True) -> dict[str, Any]:
    """The state in checkpoint file ``path``, read safely (tensors and plain values only);
    :class:`CheckpointError` if it is not a whole checkpoint of this format. ``verify=False``
    skips reading every byte for the CRCs, for a look at its plain values only."""
    if verify:
        try:
            with zipfile.ZipFile(path) as archive:
                damaged = archive.testzip()  # torch's reader checks no CRC: a flipped byte would load
        except (zipfile.BadZipFile, OSError, EOFError) as error:
            raise CheckpointError(f"{path}: truncated or not a checkpoint ({error})") from None
        if damaged is not None:
            raise CheckpointError(f"{path}: corrupted (its member {damaged} fails its CRC check)")
    try:
        # mmap: the replay tensors are read once, where the buffer copies them in.
        state = torch.load(path, map_location="cpu", weights_only=True, mmap=True)
    except pickle.UnpicklingError:
        raise CheckpointError(
            f"{path}: holds objects other than tensors and plain values; refused (loading them could run code)"
        ) from None
    except (RuntimeError, OSError, EOFError, ValueError) as error:
        raise CheckpointError(f"{path}: unreadable ({str(error).splitlines()[0]})") from None
    found = state.get("format") if isinstance(state, dict) else None
    if found != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: checkpoint format {found!r}, this octosweep reads {CHECKPOINT_FORMAT} (another version's?)"
        )
    return state


def point_of(state: dict[str, Any]) -> Point:
    return int(state["epoch"]), int(state["cycle"])


class RunDirInUse(ValueError):
    """Another process holds the run directory: the same run is going on there already."""


class RunDir:
    """The run directory of one training run (written by rank 0 only)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        # This rank's points of the newest committed sets (saved or resumed from), with the
        # replay chunks of each: its files of these stay, older ones go.
        self._committed: list[tuple[Point, Chunks]] = []
        self._replay = ReplayLog()  # this rank's buffer as saved

    @property
    def progress_csv(self) -> Path:
        return self.path / "progress.csv"

    @property
    def result_json(self) -> Path:
        return self.path / "result.json"

    @property
    def checkpoint(self) -> Path:
        """Rank 0's newest checkpoint: the one that commits a set."""
        return self.path / "checkpoints" / "last.pt"

    @property
    def previous_checkpoint(self) -> Path:
        """Rank 0's checkpoint before :attr:`checkpoint`."""
        return self.path / "checkpoints" / "previous.pt"

    def rank_checkpoint(self, rank: int, point: Point) -> Path:
        """The checkpoint of rank ``rank`` > 0 taken at ``point``."""
        return self.path / "checkpoints" / f"rank{rank}.epoch{point[0]}.cycle{point[1]}.pt"

    def replay_chunk(self, rank: int, since: int, until: int) -> Path:
        """The chunk of rank ``rank``'s replay buffer that brings it from row ``since`` of its
        stream (0: from empty, a snapshot) to row ``until``."""
        return self.path / "checkpoints" / "replay" / f"rank{rank}.rows{since}-{until}.pt"

    @contextlib.contextmanager
    def hold(self) -> Iterator[None]:
        """This process's claim on the directory while it is entered; raises
        :class:`RunDirInUse` naming the holder when another process has it.

        An ``flock`` on ``.lock``: the OS drops it when its process ends, however it ends
        (SIGKILL and a machine's crash included), so no stale lock is ever left behind."""
        self.path.mkdir(parents=True, exist_ok=True)
        with open(self.path / ".lock", "a+") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                handle.seek(0)
                holder = handle.read().strip() or "another process"
                raise RunDirInUse(
                    f"{self.path} is in use by {holder}: this run is going on already; wait for it, or stop it first"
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

    def result(self) -> dict[str, Any] | None:
        """The finished run's result, or None while it is not finished."""
        if not self.result_json.exists():
            return None
        return json.loads(self.result_json.read_text())

    def save(self, records: list[EpochRecord], state: dict[str, Any], comm: Comm | None = None) -> None:
        """Save every rank's checkpoint (all ranks call this together), then rank 0 writes
        the progress that it accounts for.

        A kill at any moment leaves a complete set: rank 0's newest file names a point whose
        files all exist (each rank keeps its files of the two newest committed points).
        """
        comm = comm or LocalComm()
        point = point_of(state)
        tag = {"format": CHECKPOINT_FORMAT, "rank": comm.rank, "ranks": comm.size}
        replay = state["replay"]
        chunk = self._replay.next_chunk(replay)
        if chunk is not None:  # before the file that lists it
            _save(self.replay_chunk(comm.rank, chunk["since"], chunk["until"]), {**chunk, **tag})
        chunks = self._replay.made_of(chunk)
        state = {**state, **tag, "replay": {**replay, "chunks": chunks}}
        if comm.rank > 0:
            _save(self.rank_checkpoint(comm.rank, point), state)
        comm.barrier()  # every other rank's files of this point are complete
        if comm.rank == 0:
            if self.checkpoint.exists():
                os.replace(self.checkpoint, self.previous_checkpoint)
            _save(self.checkpoint, state)  # commits the set
            frame = pd.DataFrame([asdict(r) for r in records], columns=PROGRESS_COLUMNS)
            write_text(self.progress_csv, frame.to_csv(index=False))
        comm.barrier()
        self._replay.saved(replay, chunk)
        self._committed = [*self._committed[-1:], (point, chunks)]
        self._prune(comm.rank)

    def _prune(self, rank: int) -> None:
        """Delete this rank's files that its committed sets do not name."""
        if rank > 0:
            keep = {self.rank_checkpoint(rank, point) for point, _ in self._committed}
            for path in self.path.glob(f"checkpoints/rank{rank}.epoch*.cycle*.pt"):
                if path not in keep:
                    path.unlink(missing_ok=True)
        keep = {self.replay_chunk(rank, *c) for _, chunks in self._committed for c in chunks}
        for path in self.path.glob(f"checkpoints/replay/rank{rank}.rows*.pt"):
            if path not in keep:
                path.unlink(missing_ok=True)

    def resume(self, load: Callable[[dict[str, Any]], None], comm: Comm | None = None, fall_back: bool = False) -> bool:
        """Load this rank's state of the newest checkpoint set with ``load`` (all ranks call
        this together); False when the run has none.

        If any rank's file is unusable, or ``load`` refuses it, that rank raises
        :class:`CheckpointError` naming it (the others wait for the abort that follows), or
        with ``fall_back`` every rank goes back to the set before, once.
        """
        comm = comm or LocalComm()
        head = self.checkpoint if self.checkpoint.exists() else self.previous_checkpoint
        if not head.exists():
            return False
        error = self._try_resume(head, load, comm)
        if self._any_failed(error, comm):
            if not fall_back or head == self.previous_checkpoint or not self.previous_checkpoint.exists():
                self._stop_on(error, comm)
            if comm.rank == 0:
                log.warning("%s; resuming from the checkpoint before it (resume.on_bad_checkpoint=previous)", error)
            self._set_aside(head, comm)
            error = self._try_resume(self.previous_checkpoint, load, comm)
            if self._any_failed(error, comm):
                self._stop_on(error, comm)
        return True

    def _try_resume(self, head: Path, load: Callable[[dict[str, Any]], None], comm: Comm) -> CheckpointError | None:
        path = head
        try:
            head_state = read_checkpoint(head, verify=comm.rank == 0)  # the others need its point only
            point, ranks = point_of(head_state), int(head_state["ranks"])
            if ranks != comm.size:
                raise CheckpointError(f"{head}: written by a run on {ranks} MPI rank(s); resume with mpi.ranks={ranks}")
            path = head if comm.rank == 0 else self.rank_checkpoint(comm.rank, point)
            state = head_state if comm.rank == 0 else read_checkpoint(path)
            if (point_of(state), state["rank"], state["ranks"]) != (point, comm.rank, ranks):
                raise CheckpointError(f"{path}: not rank {comm.rank}'s of the set that {head} commits")
            chunks = _chunk_list(state, path)
            state = self._with_chunks(state, path, comm.rank)
            try:
                load(state)
                self._replay.resumed(state["replay"])
            except (KeyError, ValueError, RuntimeError, TypeError) as error:
                raise CheckpointError(f"{path}: does not fit this run ({error})") from None
        except CheckpointError as error:
            return error
        self._committed = [(point, chunks)]
        log.info("resumed rank %d from %s (epoch %d, cycle %d)", comm.rank, path, *point)
        return None

    def _with_chunks(self, state: dict[str, Any], path: Path, rank: int) -> dict[str, Any]:
        """``state`` (rank ``rank``'s, of file ``path``) with its replay chunks read from their
        files in place of their names: what the trainer loads."""
        chunks = []
        for since, until in _chunk_list(state, path):
            chunk_path = self.replay_chunk(rank, since, until)
            if not chunk_path.exists():
                raise CheckpointError(f"{chunk_path}: missing (a replay chunk that {path} lists)")
            chunk = read_checkpoint(chunk_path)
            if (chunk.get("rank"), chunk.get("since"), chunk.get("until")) != (rank, since, until):
                raise CheckpointError(f"{chunk_path}: not the replay chunk that {path} lists")
            chunks.append(chunk)
        return {**state, "replay": {**state["replay"], "chunks": chunks}}

    @staticmethod
    def _any_failed(error: CheckpointError | None, comm: Comm) -> bool:
        return bool(comm.allreduce_sum(np.array([float(error is not None)]))[0])

    @staticmethod
    def _stop_on(error: CheckpointError | None, comm: Comm) -> None:
        if error is not None:
            raise error
        # Another rank's file is bad: its error ends the job (mpi_run.RankGuard aborts the
        # world), which this barrier, never completed, waits for.
        comm.barrier()
        raise CheckpointError("another rank's checkpoint is unusable")

    def _set_aside(self, head: Path, comm: Comm) -> None:
        """Rename the head of the set that could not be resumed to ``last.pt.bad`` (kept to be
        looked at): the next save would otherwise rotate it in as the set before. The other
        ranks' files of that set go with the next save's pruning."""
        comm.barrier()  # every rank has read the head
        if comm.rank == 0:
            os.replace(head, head.with_name(head.name + ".bad"))

    def records(self) -> list[EpochRecord]:
        """The epochs in progress.csv (none before the first epoch ends)."""
        if not self.progress_csv.exists():
            return []
        frame = pd.read_csv(self.progress_csv)
        return [EpochRecord(**row) for row in frame[PROGRESS_COLUMNS].to_dict("records")]

    def load_checkpoint(self) -> dict[str, Any] | None:
        """Rank 0's newest state (a finished or killed run's policy), or None without one."""
        if not self.checkpoint.exists():
            return None
        return self._with_chunks(read_checkpoint(self.checkpoint), self.checkpoint, 0)

    def drop_previous(self) -> None:
        """Delete the set before the newest (a finished run is never resumed): rank 0 only,
        after every rank's last save."""
        self.previous_checkpoint.unlink(missing_ok=True)
        if not self.checkpoint.exists():
            return
        head = read_checkpoint(self.checkpoint, verify=False)
        point = point_of(head)
        keep = {self.replay_chunk(0, *c) for c in _chunk_list(head, self.checkpoint)}
        for path in self.path.glob("checkpoints/rank*.epoch*.cycle*.pt"):
            if path.name.endswith(f".epoch{point[0]}.cycle{point[1]}.pt"):
                state = read_checkpoint(path, verify=False)
                keep |= {self.replay_chunk(int(state["rank"]), *c) for c in _chunk_list(state, path)}
            else:
                path.unlink(missing_ok=True)
        for path in self.path.glob("checkpoints/replay/rank*.rows*.pt"):
            if path not in keep:
                path.unlink(missing_ok=True)


def _save(path: Path, state: dict[str, Any]) -> None:
    atomic_write(path, lambda f: torch.save(state, f))


def _chunk_list(state: dict[str, Any], path: Path) -> Chunks:
    """The (since, until) of the replay chunks that checkpoint ``state`` (of ``path``) lists."""
    try:
        return [(int(since), int(until)) for since, until in state["replay"]["chunks"]]
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"{path}: its list of replay chunks is not one") from None
