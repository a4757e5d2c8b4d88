"""Running mean/std normalisation of observations and goals, as OpenAI baselines' HER does.

``x -> clip((clip(x, -obs_clip, obs_clip) - mean) / max(std, eps), -clip, clip)``, with one
set of statistics for the observation and one shared by the achieved and desired goals (they
live in the same space). Statistics are sums, so ranks combine them by adding: each rank
keeps what it has seen since the last :meth:`sync` apart and all ranks add everybody's.

The agent normalises its policy's input with it, and the replay buffer its batches: the
buffer is made with it (``normalizer`` in SB3's ``replay_buffer_kwargs``, octosweep/agents.py)
and calls ``normalize_obs`` and ``normalize_reward``, the methods of SB3's ``VecNormalize``
that SB3's buffers call.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from octosweep.distributed import Comm

GOAL_KEYS = ("achieved_goal", "desired_goal")


class RunningStats:
    """Sum, sum of squares and count of the vectors seen, by all ranks (plus local pending)."""

    def __init__(self, size: int) -> None:
        self.total = np.zeros((2, size))  # [sum, sum of squares]
        self.count = 0.0
        self.pending = np.zeros((2, size))
        self.pending_count = 0.0

    def add(self, batch: np.ndarray) -> None:
        # Rows are the leading axes; reshape(-1, 0) is ambiguous for a blind (empty) observation.
        batch = batch.reshape(int(np.prod(batch.shape[:-1])), self.total.shape[1]).astype(np.float64)
        self.pending[0] += batch.sum(axis=0)
        self.pending[1] += np.square(batch).sum(axis=0)
        self.pending_count += len(batch)

    def sync(self, comm: Comm) -> None:
        flat = np.concatenate([self.pending.ravel(), [self.pending_count]])
        flat = comm.allreduce_sum(flat)
        self.total += flat[:-1].reshape(self.total.shape)
        self.count += float(flat[-1])
        self.pending[:] = 0.0
        self.pending_count = 0.0

    def mean_std(self, eps: float) -> tuple[np.ndarray, np.ndarray]:
        count = max(self.count, 1.0)
        mean = self.total[0] / count
        var = self.total[1] / count - np.square(mean)
        return mean, np.sqrt(np.maximum(eps**2, var))


class ObsGoalNormalizer:
    """Normalises SB3 Dict observations (``observation``, ``achieved_goal``, ``desired_goal``)."""

    def __init__(
        self, obs_size: int, goal_size: int, eps: float, clip: float, obs_clip: float, enabled: bool = True
    ) -> None:
        self.eps, self.clip, self.obs_clip = eps, clip, obs_clip
        # Disabled: the statistics are still kept (and checkpointed), the values pass raw.
        self.enabled = enabled
        self.stats = {"observation": RunningStats(obs_size), "goal": RunningStats(goal_size)}
        self._refresh()

    def update(self, obs: dict[str, np.ndarray]) -> None:
        """Record a batch of raw observations (call :meth:`sync` to make them count)."""
        self.stats["observation"].add(self._clip_raw(obs["observation"]))
        for key in GOAL_KEYS:
            self.stats["goal"].add(self._clip_raw(obs[key]))

    def sync(self, comm: Comm) -> None:
        for stats in self.stats.values():
            stats.sync(comm)
        self._refresh()

    def _refresh(self) -> None:
        # float32 mean and 1/std: normalising runs on every policy call and every batch.
        self._mean_inv_std = {}
        for name, stats in self.stats.items():
            mean, std = stats.mean_std(self.eps)
            self._mean_inv_std[name] = (mean.astype(np.float32), (1.0 / std).astype(np.float32))
        self._flat_stats: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}  # flat_stats's

    def _clip_raw(self, x: np.ndarray) -> np.ndarray:
        return np.clip(x, -self.obs_clip, self.obs_clip)

    def normalize(self, key: str, value: np.ndarray) -> np.ndarray:
        """One key's values normalised, into a new float32 array.

        This runs on every policy call and batch, on small arrays, so it calls the ufuncs
        themselves, in place (np.clip's Python wrapper costs more than the arithmetic): the
        operations of the formula in the module docstring, in its order and precision.
        """
        if not self.enabled:
            return value.astype(np.float32, copy=False)
        mean, inv_std = self._mean_inv_std["observation" if key == "observation" else "goal"]
        x = np.maximum(value, -self.obs_clip)  # the raw clip, in the values' own precision
        np.minimum(x, self.obs_clip, out=x)
        x = x.astype(np.float32, copy=False)  # a new array either way: from here in place
        np.subtract(x, mean, out=x)
        np.multiply(x, inv_std, out=x)
        np.maximum(x, -self.clip, out=x)
        return np.minimum(x, self.clip, out=x)

    def normalize_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {key: self.normalize(key, value) for key, value in obs.items()}

    def normalize_flat(self, obs: dict[str, np.ndarray], keys: tuple[str, ...]) -> np.ndarray:
        """The normalised ``keys`` of ``obs``, each flattened per row, side by side (float32):
        what the networks' feature extractor (GoalInputs) makes of :meth:`normalize_obs`.

        The policy's input on every step: the raw values are put side by side first and
        normalised in one pass, against the keys' statistics side by side (the same
        element-wise operations as :meth:`normalize`, so the same values).
        """
        n = len(obs[keys[0]])
        parts = [obs[key].reshape(n, math.prod(obs[key].shape[1:])) for key in keys]
        raw = np.concatenate(parts, axis=1)
        if not self.enabled:
            return raw.astype(np.float32, copy=False)
        mean, inv_std = self.flat_stats(keys)
        np.maximum(raw, -self.obs_clip, out=raw)
        np.minimum(raw, self.obs_clip, out=raw)
        x = raw.astype(np.float32, copy=False)
        np.subtract(x, mean, out=x)
        np.multiply(x, inv_std, out=x)
        np.maximum(x, -self.clip, out=x)
        return np.minimum(x, self.clip, out=x)

    def flat_stats(self, keys: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        """The float32 mean and 1/std of ``keys`` side by side, as :meth:`normalize_flat` lays
        the keys out (both goal keys with the goals' one set)."""
        stats = self._flat_stats.get(keys)
        if stats is None:
            pairs = [self._mean_inv_std["observation" if key == "observation" else "goal"] for key in keys]
            means, inv_stds = zip(*pairs, strict=True)
            stats = self._flat_stats[keys] = (np.concatenate(means), np.concatenate(inv_stds))
        return stats

    def normalize_reward(self, reward: np.ndarray) -> np.ndarray:
        return reward

    def state_dict(self) -> dict[str, Any]:
        return {name: (s.total.copy(), s.count) for name, s in self.stats.items()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name, (total, count) in state.items():
            self.stats[name].total[:] = total
            self.stats[name].count = float(count)
        self._refresh()
