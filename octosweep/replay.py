"""The replay buffer: stable-baselines3's ``HerReplayBuffer``, with a cheaper ``sample``.

SB3 finds the transitions it may sample by scanning the episode lengths of the whole
preallocated buffer on every batch: at the thesis's 1e6 transitions that scan costs more
than relabelling the batch. Only ``add`` changes which transitions are valid, so their list
is kept until the next ``add`` (until the buffer wraps it spans only rows ``[0, pos)``).

SB3 then gathers, normalises and converts the real and the relabelled part of a batch
apart and concatenates them. :meth:`FilledHerReplayBuffer.sample` gathers the batch once
(each key's observations and next observations side by side), relabels its virtual rows in
place with SB3's own goal sampler, normalises each key once and hands the arrays to torch
without copying. It draws the same random numbers in the
same order as SB3's ``sample`` and returns the same batch (the same rows, real ones first,
the same values bit for bit); tests/test_fast_paths.py checks that against SB3's own code.
With ``n_step`` > 1 a transition's target spans it and the next ``n_step - 1`` transitions of
its episode (fewer where the episode ends first): the rewards of those steps, recomputed with
the transition's HER goal for relabelled rows, discounted and summed, the next observation of
the last step, and SB3's ``discounts`` (gamma ** steps) for the bootstrap.

A checkpoint holds the buffer as a list of *chunks* applied in order to an empty buffer.
A chunk holds the rows that a stretch of the buffer's stream of ``add`` calls wrote (rows
``since`` to ``until``, counted from the first: position ``row % buffer_size``) and the
episode bookkeeping (``ep_start``, ``ep_length``) of other rows that changed meanwhile:
SB3 rewrites the lengths of an episode that ends and zeroes those of an old one being
overwritten, rows that may lie in an earlier chunk. :meth:`FilledHerReplayBuffer.state_dict`
gives one chunk of every filled row, a snapshot (``since`` 0), as tensors over the arrays'
own memory; :class:`ReplayLog` turns it into the chunk of what changed since the state last
saved, so that a checkpoint writes only that (octosweep/rundir.py keeps each chunk in a
file of its own). Positions, fill and the open episodes' starts are plain values beside.
"""

from __future__ import annotations

from typing import Any, NamedTuple, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBufferSamples
from stable_baselines3.her import HerReplayBuffer

from octosweep.normalizer import ObsGoalNormalizer


class _Window(NamedTuple):
    """The n-step windows of a batch: buffer rows (batch, n_step), how many of them are in
    the episode (``steps``, at least 1), and the last of those (``last``)."""

    rows: np.ndarray
    steps: np.ndarray
    last: np.ndarray


def _flat(array: np.ndarray) -> np.ndarray:
    """A ``(buffer_size, n_envs, ...)`` array as one row per transition (a view)."""
    return array.reshape(array.shape[0] * array.shape[1], *array.shape[2:])


# The per-transition arrays a checkpoint holds (``observations`` and ``next_observations``
# are dicts of them, one per key); SB3's ``infos`` is left out: it stays empty unless
# copy_info_dict, which the agents never set.
_ARRAYS = ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length")
_DICT_ARRAYS = ("observations", "next_observations")
_EPISODES = ("ep_start", "ep_length")  # the bookkeeping that SB3 also writes into older rows

# Once the chunks of a saved buffer would hold more rows than this many buffers, the next
# checkpoint writes a snapshot instead (and the older chunks go): a bound on their disk space.
SNAPSHOT_AFTER = 2.0


class FilledHerReplayBuffer(HerReplayBuffer):
    """``HerReplayBuffer`` whose sampling cost grows with the batch, not with the buffer, and
    which can return n-step returns (``n_step`` > 1, discounted by ``gamma``)."""

    _valid: np.ndarray | None = None  # flat indices (row * n_envs + env) of sampleable transitions
    added = 0  # rows added since the buffer was made or reset: where its stream is
    _empty = True  # no row written yet: nothing to clear before a load

    def __init__(self, *args, n_step: int = 1, gamma: float = 0.99, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if n_step > 1 and self.copy_info_dict:
            raise NotImplementedError("n-step returns relabel without the info dicts that copy_info_dict keeps")
        self.n_step, self.gamma = int(n_step), float(gamma)

    def add(self, *args, **kwargs) -> None:
        self._valid = None
        self._empty = False
        super().add(*args, **kwargs)
        self.added += 1

    def _compute_episode_length(self, env_idx: int) -> None:
        self._valid = None
        super()._compute_episode_length(env_idx)

    def reset(self) -> None:
        self._valid = None
        super().reset()
        self.added = 0

    def columns(self) -> dict[str, np.ndarray]:
        """Every per-transition array a checkpoint holds, by name (``observations.<key>``
        for the dicts' arrays)."""
        found = {name: getattr(self, name) for name in _ARRAYS}
        for name in _DICT_ARRAYS:
            found.update({f"{name}.{key}": value for key, value in getattr(self, name).items()})
        return found

    def state_dict(self) -> dict[str, Any]:
        """The buffer's content as tensors and plain values, for ``torch.save``: one chunk of
        the filled rows, as tensors over the arrays' own memory (nothing is copied)."""
        if self.copy_info_dict:
            raise NotImplementedError("a checkpoint does not hold the info dicts that copy_info_dict keeps")
        rows = self.buffer_size if self.full else self.pos
        snapshot = {
            "since": 0,
            "until": self.added,
            "segments": [{"start": 0, "columns": {n: th.from_numpy(a[:rows]) for n, a in self.columns().items()}}],
            "patch": _patch(np.zeros(0, dtype=np.int64), self.ep_start, self.ep_length),
        }
        return {
            "buffer_size": self.buffer_size,
            "n_envs": self.n_envs,
            "pos": int(self.pos),
            "full": bool(self.full),
            "added": self.added,
            "current_ep_start": th.from_numpy(self._current_ep_start.copy()),
            "chunks": [snapshot],
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave, or the same buffer as a longer list of chunks;
        raises ``ValueError`` saying what does not fit (another buffer size, number of envs or
        observation space, chunks that do not add up to the buffer)."""
        for name in ("buffer_size", "n_envs"):
            if state[name] != getattr(self, name):
                raise ValueError(f"its replay buffer has {name} {state[name]}, this run's has {getattr(self, name)}")
        pos, full, added = int(state["pos"]), bool(state["full"]), int(state["added"])
        if (pos, full) != (added % self.buffer_size, added >= self.buffer_size):
            raise ValueError(f"its replay buffer's pos {pos} and full {full} do not fit its {added} rows added")
        check_chain(state["chunks"], added)
        if not self._empty:  # written or loaded into before: rows past the new fill must be empty again
            self._clear()
        self._empty = False
        columns = self.columns()
        for chunk in state["chunks"]:
            for segment in chunk["segments"]:
                if set(segment["columns"]) != set(columns):
                    raise ValueError(
                        f"its replay chunk rows{chunk['since']}-{chunk['until']} has arrays "
                        f"{sorted(segment['columns'])}, this run's {sorted(columns)}"
                    )
            apply_chunk(chunk, columns)
        self._current_ep_start[:] = state["current_ep_start"].numpy()
        self.pos, self.full, self.added = pos, full, added
        self._valid = None

    def _clear(self) -> None:
        for array in self.columns().values():
            array[:] = 0
        self._current_ep_start[:] = 0
        self.pos, self.full, self.added = 0, False, 0

    def valid_indices(self) -> np.ndarray:
        """What SB3's ``sample`` computes as ``valid_indices``, kept until the next ``add``."""
        if self._valid is None:
            lengths = self.ep_length if self.full else self.ep_length[: self.pos]
            self._valid = np.flatnonzero(lengths > 0)
        return self._valid

    def sample(self, batch_size: int, env=None) -> DictReplayBufferSamples:  # type: ignore[override]
        if self.copy_info_dict:  # SB3's path hands each transition's info dict to compute_reward
            return self._sb3_sample(batch_size, env)
        valid = self.valid_indices()
        if len(valid) == 0:
            raise RuntimeError("Unable to sample before the end of the first episode.")
        sampled = np.random.choice(valid, size=batch_size, replace=True)
        # SB3 relabels the first nb_virtual draws and returns the others (real) first.
        nb_virtual = int(self.her_ratio * batch_size)
        n_real = batch_size - nb_virtual
        flat = np.concatenate([sampled[nb_virtual:], sampled[:nb_virtual]])
        rows, envs = np.divmod(flat, self.n_envs)
        # A transition's target looks at the next observation of the window's last step (of
        # the transition itself, for one-step returns).
        window = self._windows(rows, envs) if self.n_step > 1 else None
        last = flat if window is None else window.last * self.n_envs + envs
        # Each key's observations and next observations, gathered into one array [obs, next].
        pairs = {}
        for key, value in self.observations.items():
            pair = pairs[key] = np.empty((2, batch_size, *value.shape[2:]), dtype=value.dtype)
            np.take(_flat(value), flat, axis=0, out=pair[0])
            np.take(_flat(self.next_observations[key]), last, axis=0, out=pair[1])

        new_goals = self._sample_goals(rows[n_real:], envs[n_real:])  # HER's goal draw (SB3's)
        pairs["desired_goal"][:, n_real:] = new_goals  # in the observation and the next one
        if window is None:
            rewards = np.take(_flat(self.rewards), flat)
            rewards[n_real:] = self._relabelled_rewards(pairs["achieved_goal"][1, n_real:], new_goals)
            discounts = None
        else:
            rewards, discounts = self._n_step_returns(window, envs, n_real, new_goals)
        dones = np.take(_flat(self.dones), last) * (1 - np.take(_flat(self.timeouts), last))

        if isinstance(env, ObsGoalNormalizer):  # element-wise: both halves in one call per key
            pairs = {key: env.normalize(key, pair) for key, pair in pairs.items()}
            obs = {key: pair[0] for key, pair in pairs.items()}
            next_obs = {key: pair[1] for key, pair in pairs.items()}
        else:
            obs = cast(dict[str, Any], self._normalize_obs({key: pair[0] for key, pair in pairs.items()}, env))
            next_obs = cast(dict[str, Any], self._normalize_obs({key: pair[1] for key, pair in pairs.items()}, env))
        # Every array here is this batch's own: torch may take it without a copy.
        tensor = th.from_numpy if self.device.type == "cpu" else lambda a: self.to_torch(a, copy=False)
        return DictReplayBufferSamples(
            observations={key: tensor(value) for key, value in obs.items()},
            actions=tensor(np.take(_flat(self.actions), flat, axis=0)),
            next_observations={key: tensor(value) for key, value in next_obs.items()},
            # Only dones that are not time-limit ends (SB3's handle_timeout_termination).
            dones=tensor(dones).reshape(-1, 1),
            rewards=tensor(self._normalize_reward(rewards.reshape(-1, 1), env)),
            discounts=None if discounts is None else tensor(discounts.reshape(-1, 1)),
        )

    def _relabelled_rewards(self, achieved: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """The env's reward for reaching ``achieved`` when the goal was ``goals`` (row by row)."""
        assert self.env is not None, "HerReplayBuffer needs its VecEnv to compute relabelled rewards"
        rewards = self.env.env_method("compute_reward", achieved, goals, [{} for _ in range(len(goals))], indices=[0])
        return rewards[0].astype(np.float32)

    def _windows(self, rows: np.ndarray, envs: np.ndarray) -> _Window:
        """The rows of each sampled transition's n-step window: it and the ``n_step - 1``
        transitions after it, cut at its episode's end (every sampled episode has ended)."""
        offsets = (rows - self.ep_start[rows, envs]) % self.buffer_size
        steps = np.minimum(self.n_step, self.ep_length[rows, envs] - offsets)
        rows_ahead = (rows[:, None] + np.arange(self.n_step)) % self.buffer_size
        return _Window(rows_ahead, steps, rows_ahead[np.arange(len(rows)), steps - 1])

    def _n_step_returns(
        self, window: _Window, envs: np.ndarray, n_real: int, new_goals: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each transition's discounted reward sum over its window, and gamma ** (its steps):
        the stored rewards for the first ``n_real`` transitions, for the others the rewards of
        their own steps recomputed with the HER goal drawn for the transition."""
        rows, envs_ahead = window.rows, np.broadcast_to(envs[:, None], window.rows.shape)
        rewards = self.rewards[rows, envs_ahead].astype(np.float32)
        achieved = self.next_observations["achieved_goal"][rows[n_real:], envs_ahead[n_real:]]
        goals = np.repeat(new_goals[:, None], self.n_step, axis=1)
        flat_shape = (-1, achieved.shape[-1])
        relabelled = self._relabelled_rewards(achieved.reshape(flat_shape), goals.reshape(flat_shape))
        rewards[n_real:] = relabelled.reshape(rewards[n_real:].shape)
        inside = np.arange(self.n_step) < window.steps[:, None]
        powers = self.gamma ** np.arange(self.n_step, dtype=np.float32)
        returns = (rewards * powers * inside).sum(axis=1, dtype=np.float32)
        return returns, (self.gamma**window.steps).astype(np.float32)

    def _sb3_sample(self, batch_size: int, env=None) -> DictReplayBufferSamples:
        """SB3's own ``sample``, shown only the filled rows until the buffer wraps."""
        if self.full:
            return super().sample(batch_size, env)
        capacity_lengths = self.ep_length
        self.ep_length = capacity_lengths[: self.pos]  # a view: SB3's writes still land in place
        try:
            return super().sample(batch_size, env)
        finally:
            self.ep_length = capacity_lengths


# --- checkpoint chunks ------------------------------------------------------------------

Range = tuple[int, int]  # positions [start, stop) of the buffer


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
    """Write ``chunk`` into ``columns`` (the buffer's arrays by :meth:`FilledHerReplayBuffer.columns`
    name, or some of them); ``ValueError`` saying what does not fit."""
    name = f"rows{chunk['since']}-{chunk['until']}"
    buffer_size = len(next(iter(columns.values())))
    segments = [(int(s["start"]), s["columns"]) for s in chunk["segments"]]
    lengths = [len(next(iter(c.values()), [])) for _, c in segments]
    expected = stream_ranges(int(chunk["since"]), int(chunk["until"]), buffer_size)
    held = [(start, start + n) for (start, _), n in zip(segments, lengths)]
    if _merged(held) != _merged(expected) or sum(lengths) != sum(b - a for a, b in expected):
        raise ValueError(f"its replay chunk {name} does not hold the rows of its range")
    for (start, sources), n in zip(segments, lengths):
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
        """The chunk that brings the saved buffer to ``state`` (a
        :meth:`FilledHerReplayBuffer.state_dict`): the rows added since and the bookkeeping
        of others that changed, or the whole snapshot when there is no saved state to build
        on or the chunks would grow past :data:`SNAPSHOT_AFTER` buffers; None if nothing changed."""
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
