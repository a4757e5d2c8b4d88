"""What a run leaves in its directory, written so that a kill at any moment loses at most
what came after its last checkpoint: every file is written atomically (``octosweep.files``).

Layout (see docs/CONTRACTS.md): ``config.yaml``, ``progress.csv``, ``result.json``,
``checkpoints/``, ``episodes.parquet`` + ``evaluation.json``.

:class:`RunDir` is the directory's paths and the reads of its finished files; the parts
with more to them are their own modules, which it hands the work to:

- octosweep/checkpoint.py: a checkpoint file (its format, safe reading, :class:`CheckpointError`)
  and where each lies;
- octosweep/checkpoint_set.py: every rank's checkpoints saved as one set (two-phase
  commit), resumed from, and pruned;
- octosweep/lock.py: one process at a time in the directory (:class:`RunDirInUse`).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, ContextManager

import pandas as pd

from octosweep import lock
from octosweep.checkpoint import CHECKPOINT_FORMAT, CheckpointError, CheckpointFiles, Point, point_of, read_checkpoint
from octosweep.checkpoint_set import CheckpointSet
from octosweep.distributed import Comm, LocalComm
from octosweep.files import write_text
from octosweep.lock import RunDirInUse
from octosweep.run_files import PROGRESS_COLUMNS, PROGRESS_OPTIONAL, EpochRecord

# Re-exported: the names octosweep.rundir has always given its users.
__all__ = ["CHECKPOINT_FORMAT", "CheckpointError", "RunDir", "RunDirInUse", "point_of", "read_checkpoint"]


class RunDir:
    """The run directory of one training run: where each of its files lies, and the reads
    of them (written by rank 0 only)."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.checkpoints = CheckpointFiles(self.path / "checkpoints")
        self._sets = CheckpointSet(self.checkpoints)  # this rank's saves and resume, in order

    # --- paths ----------------------------------------------------------------------------

    @property
    def progress_csv(self) -> Path:
        return self.path / "progress.csv"

    @property
    def result_json(self) -> Path:
        return self.path / "result.json"

    @property
    def checkpoint(self) -> Path:
        """Rank 0's newest checkpoint: the one that commits a set."""
        return self.checkpoints.head

    @property
    def previous_checkpoint(self) -> Path:
        """Rank 0's checkpoint before :attr:`checkpoint`."""
        return self.checkpoints.previous

    def rank_checkpoint(self, rank: int, point: Point) -> Path:
        """The checkpoint of rank ``rank`` > 0 taken at ``point``."""
        return self.checkpoints.rank(rank, point)

    def replay_chunk(self, rank: int, since: int, until: int) -> Path:
        """The chunk of rank ``rank``'s replay buffer that brings it from row ``since`` of its
        stream (0: from empty, a snapshot) to row ``until``."""
        return self.checkpoints.replay_chunk(rank, since, until)

    def hold(self) -> ContextManager[None]:
        """This process's claim on the directory while it is entered (:func:`octosweep.lock.hold`);
        raises :class:`RunDirInUse` naming the holder when another process has it."""
        return lock.hold(self.path)

    # --- the finished files -----------------------------------------------------------------

    def result(self) -> dict[str, Any] | None:
        """The finished run's result, or None while it is not finished."""
        if not self.result_json.exists():
            return None
        return json.loads(self.result_json.read_text())

    def records(self) -> list[EpochRecord]:
        """The epochs in progress.csv (none before the first epoch ends)."""
        if not self.progress_csv.exists():
            return []
        frame = pd.read_csv(self.progress_csv)
        # A column added since the file was written takes its default: what that run did.
        frame = frame[[c for c in PROGRESS_COLUMNS if c in frame.columns]]
        for column in (c for c in PROGRESS_OPTIONAL if c in frame.columns):  # an empty cell is None
            frame[column] = frame[column].astype(object).where(frame[column].notna(), None)
        return [EpochRecord(**row) for row in frame.to_dict("records")]

    def write_progress(self, records: list[EpochRecord]) -> None:
        """progress.csv of these epochs."""
        frame = pd.DataFrame([asdict(r) for r in records], columns=PROGRESS_COLUMNS)
        write_text(self.progress_csv, frame.to_csv(index=False))

    # --- checkpoints (octosweep.checkpoint_set) ---------------------------------------------

    def save(self, records: list[EpochRecord], state: dict[str, Any], comm: Comm | None = None) -> None:
        """Save every rank's checkpoint (all ranks call this together), then rank 0 writes
        the progress that it accounts for (:meth:`CheckpointSet.save`)."""
        self._sets.save(state, comm or LocalComm(), on_commit=lambda: self.write_progress(records))

    def resume(self, load: Callable[[dict[str, Any]], None], comm: Comm | None = None, fall_back: bool = False) -> bool:
        """Load this rank's state of the newest checkpoint set with ``load`` (all ranks call
        this together); False when the run has none (:meth:`CheckpointSet.resume`: a bad
        file is a :class:`CheckpointError`, or with ``fall_back`` the set before is tried)."""
        return self._sets.resume(load, comm or LocalComm(), fall_back=fall_back)

    def load_checkpoint(self) -> dict[str, Any] | None:
        """Rank 0's newest state (a finished or killed run's policy), or None without one."""
        return self._sets.load_head()

    def drop_previous(self) -> None:
        """Delete the set before the newest (a finished run is never resumed): rank 0 only,
        after every rank's last save."""
        self._sets.drop_previous()
