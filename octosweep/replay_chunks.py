"""A replay buffer in a checkpoint: as a list of *chunks* applied in order to an empty buffer.

A chunk holds the rows that a stretch of the buffer's stream of ``add`` calls wrote (rows
``since`` to ``until``, counted from the first: position ``row % buffer_size``) and the
episode bookkeeping (``ep_start``, ``ep_length``) of other rows that changed meanwhile:
SB3 rewrites the lengths of an episode that ends and zeroes those of an old one being
overwritten, rows that may lie in an earlier chunk. :func:`replay_state` gives one chunk of
every filled row, a snapshot (``since`` 0), as tensors over the arrays' own memory (what the
buffer's ``state_dict`` returns); :class:`ReplayLog` turns it into the chunk of what changed
since the state last saved, so that a checkpoint writes only that (octosweep/checkpoint_set.py
keeps each chunk in a file of its own). Positions, fill and the open episodes' starts are
plain values beside.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.her import HerReplayBuffer

# The per-transition arrays a checkpoint holds (``observations`` and ``next_observations``
# are dicts of them, one per key); SB3's ``infos`` is left out: it stays empty unless
# copy_info_dict, which the agents never set.
_ARRAYS = ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length")
_DICT_ARRAYS = ("observations", "next_observations")
_EPISODES = ("ep_start", "ep_length")  # the bookkeeping that SB3 also writes into older rows

# Once the chunks of a saved buffer would hold more rows than this many buffers, the next
# checkpoint writes a snapshot instead (and the older chunks go): a bound on their disk space.
SNAPSHOT_AFTER = 2.0

Range = tuple[int, int]  # positions [start, stop) of the buffer


def replay_columns(buffer: HerReplayBuffer) -> dict[str, np.ndarray]:
    """Every per-transition array of ``buffer`` a checkpoint holds, by name
    (``observations.<key>`` for the dicts' arrays)."""
    found = {name: getattr(buffer, name) for name in _ARRAYS}
    for name in _DICT_ARRAYS:
        found.update({f"{name}.{key}": value for key, value in getattr(buffer, name).items()})
    return found


def replay_state(buffer: HerReplayBuffer, added: int) -> dict[str, Any]:
    """``buffer``'s content (``added`` rows into its stream) as tensors and plain values, for
    ``torch.save``: one chunk of the filled rows, as tensors over the arrays' own memory
    (nothing is copied)."""
    if buffer.copy_info_dict:
        raise NotImplementedError("a checkpoint does not hold the info dicts that copy_info_dict keeps")
    rows = buffer.buffer_size if buffer.full else buffer.pos
    snapshot = {
        "since": 0,
        "until": added,
        "segments": [{"start": 0, "columns": {n: th.from_numpy(a[:rows]) for n, a in replay_columns(buffer).items()}}],
        "patch": _patch(np.zeros(0, dtype=np.int64), buffer.ep_start, buffer.ep_length),
    }
    return {
        "buffer_size": buffer.buffer_size,
        "n_envs": buffer.n_envs,
        "pos": int(buffer.pos),
        "full": bool(buffer.full),
        "added": added,
        "current_ep_start": th.from_numpy(buffer._current_ep_start.copy()),
        "chunks": [snapshot],
    }


def check_replay_state(buffer: HerReplayBuffer, state: dict[str, Any]) -> tuple[int, bool, int]:
    """The ``pos``, ``full`` and ``added`` of ``state`` (:func:`replay_state`'s, or the same
    buffer as a longer list of chunks), once it is seen to fit ``buffer``; ``ValueError``
    saying what does not (another buffer size or number of envs, chunks that do not add up
    to the buffer). Checks what it can before anything is written."""
    for name in ("buffer_size", "n_envs"):
        if state[name] != getattr(buffer, name):
            raise ValueError(f"its replay buffer has {name} {state[name]}, this run's has {getattr(buffer, name)}")
    pos, full, added = int(state["pos"]), bool(state["full"]), int(state["added"])
    if (pos, full) != (added % buffer.buffer_size, added >= buffer.buffer_size):
        raise ValueError(f"its replay buffer's pos {pos} and full {full} do not fit its {added} rows added")
    check_chain(state["chunks"], added)
    return pos, full, added


def write_replay_state(buffer: HerReplayBuffer, state: dict[str, Any]) -> None:
    """Write the chunks of ``state`` (checked by :func:`check_replay_state`) into ``buffer``'s
    arrays, and its open episodes' starts; ``ValueError`` where a chunk holds other arrays
    (another observation space) or rows of other shapes."""
    columns = replay_columns(buffer)
    for chunk in state["chunks"]:
        for segment in chunk["segments"]:
            if set(segment["columns"]) != set(columns):
                raise ValueError(
                    f"its replay chunk rows{chunk['since']}-{chunk['until']} has arrays "
                    f"{sorted(segment['columns'])}, this run's {sorted(columns)}"
                )
        apply_chunk(chunk, columns)
    buffer._current_ep_start[:] = state["current_ep_start"].numpy()


def stream_ranges(since: int, until: int, buffer_size: int) -> list[Range]:
    """The positions that rows ``since`` to ``until`` of the stream were written to, as they
    are now (a row overwritten since is not there any more): one range, or two where the
    stream wraps past the buffer's end."""
    first = max(since, until - buffer_size)
    if first >= until:
        return []
    start, stop = first % buffer_size, until % buffer_size or buffer_size
    return [(start, stop)] if start < stop else [(start, buffer_size), (0, stop)]


def _merged(ranges: list[Range]) -> list[Range]:
    """``ranges`` sorted, touching ones joined: two lists cover the same positions iff equal."""
    merged: list[Range] = []
    for start, stop in sorted(r for r in ranges if r[0] < r[1]):
        if merged and start <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(stop, merged[-1][1]))
        else:
            merged.append((start, stop))
    return merged


def chunk_rows(chunk: dict[str, Any]) -> int:
    """The buffer rows that ``chunk``'s segments hold."""
    return sum(len(next(iter(s["columns"].values()))) for s in chunk["segments"])


def apply_chunk(chunk: dict[str, Any], columns: dict[str, np.ndarray]) -> None:
    """Write ``chunk`` into ``columns`` (a buffer's arrays by :func:`replay_columns` name, or
    some of them); ``ValueError`` saying what does not fit."""
    name = f"rows{chunk['since']}-{chunk['until']}"
    buffer_size = len(next(iter(columns.values())))
    segments = [(int(s["start"]), s["columns"]) for s in chunk["segments"]]
    lengths = [len(next(iter(c.values()), [])) for _, c in segments]
    expected = stream_ranges(int(chunk["since"]), int(chunk["until"]), buffer_size)
    held = [(start, start + n) for (start, _), n in zip(segments, lengths, strict=True)]
    if _merged(held) != _merged(expected) or sum(lengths) != sum(b - a for a, b in expected):
        raise ValueError(f"its replay chunk {name} does not hold the rows of its range")
    for (start, sources), n in zip(segments, lengths, strict=True):
        for key, array in columns.items():
            _check(name, key, sources[key].numpy(), (n, *array.shape[1:]), array.dtype)
            array[start : start + n] = sources[key].numpy()
    patch = chunk["patch"]
    rows = patch["rows"].numpy()
    if rows.size and (rows.min() < 0 or rows.max() >= buffer_size):
        raise ValueError(f"its replay chunk {name} patches rows outside the buffer")
    for key in _EPISODES:
        if key in columns:
            _check(name, key, patch[key].numpy(), (len(rows), *columns[key].shape[1:]), columns[key].dtype)
            columns[key][rows] = patch[key].numpy()


def _check(chunk: str, name: str, source: np.ndarray, shape: tuple[int, ...], dtype: np.dtype) -> None:
    if source.shape != shape or source.dtype != dtype:
        raise ValueError(
            f"its replay chunk {chunk}'s {name} is {source.dtype}{list(source.shape)}, this run's {dtype}{list(shape)}"
        )


def check_chain(chunks: list[dict[str, Any]], added: int) -> None:
    """``ValueError`` unless ``chunks`` follow each other from an empty buffer to row ``added``."""
    until = 0
    for chunk in chunks:
        since = int(chunk["since"])
        if since != until or int(chunk["until"]) < since:
            raise ValueError(f"its replay chunk rows{since}-{chunk['until']} does not follow rows ..-{until}")
        until = int(chunk["until"])
    if until != added:
        raise ValueError(f"its replay chunks end at row {until}, its buffer at {added}")


def _patch(rows: np.ndarray, ep_start: np.ndarray, ep_length: np.ndarray) -> dict[str, th.Tensor]:
    """The episode bookkeeping of buffer rows ``rows``, as a chunk holds it."""
    return {
        "rows": th.from_numpy(rows),
        "ep_start": th.from_numpy(ep_start[rows]),
        "ep_length": th.from_numpy(ep_length[rows]),
    }


class ReplayLog:
    """What of one buffer is saved already, so that its next checkpoint holds only the rest.

    It keeps the list of chunks the last saved state is made of and that state's episode
    bookkeeping; :meth:`next_chunk` is the chunk to save beside it, :meth:`saved` takes it
    in once it is committed, :meth:`resumed` starts from a state read back.
    """

    def __init__(self) -> None:
        self.chunks: list[tuple[int, int, int]] = []  # (since, until, rows held) of each
        self._episodes: dict[str, np.ndarray] = {}  # ep_start and ep_length as saved

    def made_of(self, chunk: dict[str, Any] | None) -> list[tuple[int, int]]:
        """(since, until) of every chunk, in order, that a buffer saved with ``chunk``
        (``next_chunk``'s) is made of."""
        return [(since, until) for since, until, _ in self._after(chunk)]

    def _after(self, chunk: dict[str, Any] | None) -> list[tuple[int, int, int]]:
        if chunk is None:
            return self.chunks
        entry = (int(chunk["since"]), int(chunk["until"]), chunk_rows(chunk))
        return [entry] if entry[0] == 0 else [*self.chunks, entry]  # a snapshot starts the list

    def next_chunk(self, state: dict[str, Any]) -> dict[str, Any] | None:
        """The chunk that brings the saved buffer to ``state`` (a :func:`replay_state`): the
        rows added since and the bookkeeping of others that changed, or the whole snapshot
        when there is no saved state to build on or the chunks would grow past
        :data:`SNAPSHOT_AFTER` buffers; None if nothing changed."""
        (snapshot,) = state["chunks"]
        size, until = int(state["buffer_size"]), int(state["added"])
        since = self.chunks[-1][1] if self.chunks else 0
        if until == since and self.chunks:
            return None
        ranges = stream_ranges(since, until, size)
        new = sum(stop - start for start, stop in ranges)
        held = sum(rows for _, _, rows in self.chunks)
        if not self.chunks or until < since or held + new > SNAPSHOT_AFTER * size:
            return snapshot
        columns = {name: tensor.numpy() for name, tensor in snapshot["segments"][0]["columns"].items()}
        # Sliced as arrays, not tensors: torch.save writes a tensor's whole storage.
        segments = [{"start": a, "columns": {n: th.from_numpy(c[a:b]) for n, c in columns.items()}} for a, b in ranges]
        rows = len(columns["ep_start"])
        changed = np.zeros(rows, dtype=bool)
        for key in _EPISODES:
            changed |= (columns[key] != self._episodes[key][:rows]).reshape(rows, -1).any(axis=1)
        for a, b in ranges:  # these rows' segments hold them whole
            changed[a:b] = False
        patch = _patch(np.flatnonzero(changed), columns["ep_start"], columns["ep_length"])
        return {"since": since, "until": until, "segments": segments, "patch": patch}

    def saved(self, state: dict[str, Any], chunk: dict[str, Any] | None) -> None:
        """``state`` is committed, saved as the chunks before and ``chunk`` (``next_chunk``'s)."""
        self.chunks = self._after(chunk)
        size, n_envs = int(state["buffer_size"]), int(state["n_envs"])
        (snapshot,) = state["chunks"]
        for key in _EPISODES:
            source = snapshot["segments"][0]["columns"][key].numpy()
            saved = self._episodes[key] = np.zeros((size, n_envs), dtype=source.dtype)
            saved[: len(source)] = source

    def resumed(self, state: dict[str, Any]) -> None:
        """The saved buffer is ``state`` (chunks read back and loaded)."""
        size, n_envs = int(state["buffer_size"]), int(state["n_envs"])
        self.chunks = [(int(c["since"]), int(c["until"]), chunk_rows(c)) for c in state["chunks"]]
        self._episodes = {key: np.zeros((size, n_envs), dtype=np.int64) for key in _EPISODES}
        for chunk in state["chunks"]:
            apply_chunk(chunk, self._episodes)
