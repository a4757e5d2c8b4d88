"""Checkpoints of every rank at once, written so that a kill at any moment leaves a whole set.

Every rank saves its own state (its replay buffer above all); rank 0's file,
``checkpoints/last.pt``, is written last, once every other rank's file of the same point
(``checkpoints/rank<k>.epoch<e>.cycle<c>.pt``) is complete, so it is what commits a set (a
two-phase commit: the other ranks' files, a barrier, rank 0's). The set before stays
(``previous.pt``, and each rank's file of that point), both for a kill in the middle of a
save and for ``resume.on_bad_checkpoint=previous``. Every file records the point it was
taken at and the number of ranks, and a resume checks that they match.

A rank's replay buffer is not in its checkpoint file but in chunk files beside it
(``checkpoints/replay/rank<k>.rows<since>-<until>.pt``, octosweep/replay_chunks.py): a save
writes the chunk of the rows added since the set before (now and then a snapshot of them
all) before the file that lists the chunks its buffer is made of, so that a checkpoint's
size stays that of an epoch's rows as the buffer grows. A rank deletes its files (and
chunks) that neither of its two newest committed sets lists.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from octosweep.checkpoint import (
    CHECKPOINT_FORMAT,
    CheckpointError,
    CheckpointFiles,
    Chunks,
    Point,
    chunk_list,
    point_of,
    read_checkpoint,
    write_checkpoint,
)
from octosweep.distributed import Comm
from octosweep.replay_chunks import ReplayLog

log = logging.getLogger(__name__)


class CheckpointSet:
    """One rank's side of the run's checkpoint sets: saves a set together with the other
    ranks (all call :meth:`save` together), resumes from the newest usable one, and deletes
    this rank's files that no set it may still need lists.

    It remembers what this rank saved or resumed from (the replay chunks above all), so one
    instance serves a whole run on its rank.
    """

    def __init__(self, files: CheckpointFiles) -> None:
        self.files = files
        # This rank's points of the newest committed sets (saved or resumed from), with the
        # replay chunks of each: its files of these stay, older ones go.
        self._committed: list[tuple[Point, Chunks]] = []
        self._replay = ReplayLog()  # this rank's buffer as saved

    # --- saving ---------------------------------------------------------------------------

    def save(self, state: dict[str, Any], comm: Comm, on_commit: Callable[[], None] | None = None) -> None:
        """Save this rank's ``state`` as its part of the set of ``state``'s point; rank 0 calls
        ``on_commit`` once its file has committed the set, before any rank goes on.

        A kill at any moment leaves a complete set: rank 0's newest file names a point whose
        files all exist (each rank keeps its files of the two newest committed points).
        """
        point = point_of(state)
        tag = {"format": CHECKPOINT_FORMAT, "rank": comm.rank, "ranks": comm.size}
        replay = state["replay"]
        chunk = self._replay.next_chunk(replay)
        if chunk is not None:  # before the file that lists it
            write_checkpoint(self.files.replay_chunk(comm.rank, chunk["since"], chunk["until"]), {**chunk, **tag})
        chunks = self._replay.made_of(chunk)
        state = {**state, **tag, "replay": {**replay, "chunks": chunks}}
        if comm.rank > 0:
            write_checkpoint(self.files.rank(comm.rank, point), state)
        comm.barrier()  # every other rank's files of this point are complete
        if comm.rank == 0:
            if self.files.head.exists():
                os.replace(self.files.head, self.files.previous)
            write_checkpoint(self.files.head, state)  # commits the set
            if on_commit is not None:
                on_commit()
        comm.barrier()
        self._replay.saved(replay, chunk)
        self._committed = [*self._committed[-1:], (point, chunks)]
        self._prune(comm.rank)

    def _prune(self, rank: int) -> None:
        """Delete this rank's files that its committed sets do not name."""
        if rank > 0:
            keep = {self.files.rank(rank, point) for point, _ in self._committed}
            for path in self.files.rank_files(rank):
                if path not in keep:
                    path.unlink(missing_ok=True)
        keep = {self.files.replay_chunk(rank, *c) for _, chunks in self._committed for c in chunks}
        for path in self.files.replay_chunks(rank):
            if path not in keep:
                path.unlink(missing_ok=True)

    def drop_previous(self) -> None:
        """Delete the set before the newest (a finished run is never resumed): rank 0 only,
        after every rank's last save."""
        self.files.previous.unlink(missing_ok=True)
        head_path = self.files.head
        if not head_path.exists():
            return
        head = read_checkpoint(head_path, verify=False)
        point = point_of(head)
        keep = {self.files.replay_chunk(0, *c) for c in chunk_list(head, head_path)}
        for path in self.files.rank_files():
            if path.name.endswith(f".epoch{point[0]}.cycle{point[1]}.pt"):
                state = read_checkpoint(path, verify=False)
                keep |= {self.files.replay_chunk(int(state["rank"]), *c) for c in chunk_list(state, path)}
            else:
                path.unlink(missing_ok=True)
        for path in self.files.replay_chunks():
            if path not in keep:
                path.unlink(missing_ok=True)

    # --- reading --------------------------------------------------------------------------

    def load_head(self) -> dict[str, Any] | None:
        """Rank 0's newest state with its replay chunks read in, or None without one."""
        head = self.files.head
        if not head.exists():
            return None
        return self._with_chunks(read_checkpoint(head), head, 0)

    def resume(self, load: Callable[[dict[str, Any]], None], comm: Comm, fall_back: bool = False) -> bool:
        """Load this rank's state of the newest set with ``load`` (all ranks call this
        together); False when there is none.

        If any rank's file is unusable, or ``load`` refuses it, that rank raises
        :class:`CheckpointError` naming it (the others wait for the abort that follows), or
        with ``fall_back`` every rank goes back to the set before, once.
        """
        files = self.files
        head = files.head if files.head.exists() else files.previous
        if not head.exists():
            return False
        error = self._try_resume(head, load, comm)
        if _any_failed(error, comm):
            if not fall_back or head == files.previous or not files.previous.exists():
                _stop_on(error, comm)
            if comm.rank == 0:
                log.warning("%s; resuming from the checkpoint before it (resume.on_bad_checkpoint=previous)", error)
            self._set_aside(head, comm)
            error = self._try_resume(files.previous, load, comm)
            if _any_failed(error, comm):
                _stop_on(error, comm)
        return True

    def _try_resume(self, head: Path, load: Callable[[dict[str, Any]], None], comm: Comm) -> CheckpointError | None:
        path = head
        try:
            head_state = read_checkpoint(head, verify=comm.rank == 0)  # the others need its point only
            point, ranks = point_of(head_state), int(head_state["ranks"])
            if ranks != comm.size:
                raise CheckpointError(f"{head}: written by a run on {ranks} MPI rank(s); resume with mpi.ranks={ranks}")
            path = head if comm.rank == 0 else self.files.rank(comm.rank, point)
            state = head_state if comm.rank == 0 else read_checkpoint(path)
            if (point_of(state), state["rank"], state["ranks"]) != (point, comm.rank, ranks):
                raise CheckpointError(f"{path}: not rank {comm.rank}'s of the set that {head} commits")
            chunks = chunk_list(state, path)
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
        for since, until in chunk_list(state, path):
            chunk_path = self.files.replay_chunk(rank, since, until)
            if not chunk_path.exists():
                raise CheckpointError(f"{chunk_path}: missing (a replay chunk that {path} lists)")
            chunk = read_checkpoint(chunk_path)
            if (chunk.get("rank"), chunk.get("since"), chunk.get("until")) != (rank, since, until):
                raise CheckpointError(f"{chunk_path}: not the replay chunk that {path} lists")
            chunks.append(chunk)
        return {**state, "replay": {**state["replay"], "chunks": chunks}}

    def _set_aside(self, head: Path, comm: Comm) -> None:
        """Rename the head of the set that could not be resumed to ``last.pt.bad`` (kept to be
        looked at): the next save would otherwise rotate it in as the set before. The other
        ranks' files of that set go with the next save's pruning."""
        comm.barrier()  # every rank has read the head
        if comm.rank == 0:
            os.replace(head, head.with_name(head.name + ".bad"))


def _any_failed(error: CheckpointError | None, comm: Comm) -> bool:
    return bool(comm.allreduce_sum(np.array([float(error is not None)]))[0])


def _stop_on(error: CheckpointError | None, comm: Comm) -> None:
    if error is not None:
        raise error
    # Another rank's file is bad: its error ends the job (mpi_run.RankGuard aborts the
    # world), which this barrier, never completed, waits for.
    comm.barrier()
    raise CheckpointError("another rank's checkpoint is unusable")
