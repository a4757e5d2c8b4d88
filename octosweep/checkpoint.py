"""The checkpoint files: what one holds, how it is written and read, and where each lies.

A checkpoint in a shared run directory is input that anybody with write access to it could
have changed: it holds tensors and plain values only and is read with
``torch.load(weights_only=True)`` after its zip members' CRCs are checked, and whatever is
wrong with it ends in a one-line :class:`CheckpointError` naming the file.

The files of a run's ``checkpoints/`` (:class:`CheckpointFiles`, see docs/CONTRACTS.md):
rank 0's ``last.pt`` (the head, which commits a set) and ``previous.pt`` (the set before),
every other rank's ``rank<k>.epoch<e>.cycle<c>.pt``, and the replay chunks
``replay/rank<k>.rows<since>-<until>.pt`` (octosweep/replay_chunks.py). How a set of them is
written and read back across ranks is octosweep/checkpoint_set.py's.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from octosweep.files import atomic_write

# Raised with every change to what a checkpoint holds; a file of another format is refused.
CHECKPOINT_FORMAT = 3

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


def write_checkpoint(path: Path, state: dict[str, Any]) -> None:
    """``state`` into ``path`` whole or not at all (a temp file renamed over it)."""
    atomic_write(path, lambda f: torch.save(state, f))


def point_of(state: dict[str, Any]) -> Point:
    """Where checkpoint ``state`` was taken."""
    return int(state["epoch"]), int(state["cycle"])


def chunk_list(state: dict[str, Any], path: Path) -> Chunks:
    """The (since, until) of the replay chunks that checkpoint ``state`` (of ``path``) lists."""
    try:
        return [(int(since), int(until)) for since, until in state["replay"]["chunks"]]
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"{path}: its list of replay chunks is not one") from None


class CheckpointFiles:
    """Where the checkpoint files of one run lie (in its ``checkpoints/``): names only."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory

    @property
    def head(self) -> Path:
        """Rank 0's newest checkpoint: the one that commits a set."""
        return self.directory / "last.pt"

    @property
    def previous(self) -> Path:
        """Rank 0's checkpoint before :attr:`head`."""
        return self.directory / "previous.pt"

    def rank(self, rank: int, point: Point) -> Path:
        """The checkpoint of rank ``rank`` > 0 taken at ``point``."""
        return self.directory / f"rank{rank}.epoch{point[0]}.cycle{point[1]}.pt"

    def replay_chunk(self, rank: int, since: int, until: int) -> Path:
        """The chunk of rank ``rank``'s replay buffer that brings it from row ``since`` of its
        stream (0: from empty, a snapshot) to row ``until``."""
        return self.directory / "replay" / f"rank{rank}.rows{since}-{until}.pt"

    def rank_files(self, rank: int | None = None) -> list[Path]:
        """The checkpoints of rank ``rank`` > 0 there are (of every rank > 0: None)."""
        return list(self.directory.glob(f"rank{'*' if rank is None else rank}.epoch*.cycle*.pt"))

    def replay_chunks(self, rank: int | None = None) -> list[Path]:
        """The replay chunks of rank ``rank`` there are (of every rank: None)."""
        return list(self.directory.glob(f"replay/rank{'*' if rank is None else rank}.rows*.pt"))
