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

A checkpoint holds the buffer as :meth:`FilledHerReplayBuffer.state_dict` gives it: the
filled rows only (``[0, pos)`` until the buffer wraps, then all of them) as tensors that
share the arrays' memory, and the positions and episode bookkeeping as plain values.
"""

from __future__ import annotations

from typing import Any, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBufferSamples
from stable_baselines3.her import HerReplayBuffer

from octosweep.normalizer import ObsGoalNormalizer


def _flat(array: np.ndarray) -> np.ndarray:
    """A ``(buffer_size, n_envs, ...)`` array as one row per transition (a view)."""
    return array.reshape(array.shape[0] * array.shape[1], *array.shape[2:])


# The per-transition arrays a checkpoint holds (``observations`` and ``next_observations``
# are dicts of them, one per key); SB3's ``infos`` is left out: it stays empty unless
# copy_info_dict, which the agents never set.
_ARRAYS = ("actions", "rewards", "dones", "timeouts", "ep_start", "ep_length")
_DICT_ARRAYS = ("observations", "next_observations")


class FilledHerReplayBuffer(HerReplayBuffer):
    """``HerReplayBuffer`` whose sampling cost grows with the batch, not with the buffer."""

    _valid: np.ndarray | None = None  # flat indices (row * n_envs + env) of sampleable transitions

    def add(self, *args, **kwargs) -> None:
        self._valid = None
        super().add(*args, **kwargs)

    def _compute_episode_length(self, env_idx: int) -> None:
        self._valid = None
        super()._compute_episode_length(env_idx)

    def reset(self) -> None:
        self._valid = None
        super().reset()

    def state_dict(self) -> dict[str, Any]:
        """The buffer's content as tensors and plain values, for ``torch.save``: the filled
        rows only, as tensors over the arrays' own memory (nothing is copied)."""
        if self.copy_info_dict:
            raise NotImplementedError("a checkpoint does not hold the info dicts that copy_info_dict keeps")
        rows = self.buffer_size if self.full else self.pos
        state: dict[str, Any] = {
            "buffer_size": self.buffer_size,
            "n_envs": self.n_envs,
            "pos": int(self.pos),
            "full": bool(self.full),
            "current_ep_start": th.from_numpy(self._current_ep_start.copy()),
        }
        for name in _ARRAYS:
            state[name] = th.from_numpy(getattr(self, name)[:rows])
        for name in _DICT_ARRAYS:
            state[name] = {key: th.from_numpy(value[:rows]) for key, value in getattr(self, name).items()}
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave; raises ``ValueError`` saying what does not
        fit (another buffer size, number of envs or observation space)."""
        for name in ("buffer_size", "n_envs"):
            if state[name] != getattr(self, name):
                raise ValueError(f"its replay buffer has {name} {state[name]}, this run's has {getattr(self, name)}")
        pos, full = int(state["pos"]), bool(state["full"])
        rows = self.buffer_size if full else pos
        if self.pos or self.full:  # loaded into before: rows past the new fill must be empty again
            self._clear()
        targets = [(name, getattr(self, name), state[name]) for name in _ARRAYS]
        for name in _DICT_ARRAYS:
            arrays = getattr(self, name)
            if set(state[name]) != set(arrays):
                raise ValueError(f"its replay {name} has keys {sorted(state[name])}, this run's {sorted(arrays)}")
            targets += [(f"{name}[{key}]", arrays[key], state[name][key]) for key in arrays]
        for name, array, tensor in targets:
            source = tensor.numpy()
            if source.shape != (rows, *array.shape[1:]) or source.dtype != array.dtype:
                raise ValueError(
                    f"its replay {name} is {source.dtype}{list(source.shape)}, "
                    f"this run's {array.dtype}{[rows, *array.shape[1:]]}"
                )
            array[:rows] = source
        self._current_ep_start[:] = state["current_ep_start"].numpy()
        self.pos, self.full = pos, full
        self._valid = None

    def _clear(self) -> None:
        for name in _ARRAYS:
            getattr(self, name)[:] = 0
        for name in _DICT_ARRAYS:
            for array in getattr(self, name).values():
                array[:] = 0
        self._current_ep_start[:] = 0
        self.pos, self.full = 0, False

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
        # Each key's observations and next observations, gathered into one array [obs, next].
        pairs = {}
        for key, value in self.observations.items():
            pair = pairs[key] = np.empty((2, batch_size, *value.shape[2:]), dtype=value.dtype)
            np.take(_flat(value), flat, axis=0, out=pair[0])
            np.take(_flat(self.next_observations[key]), flat, axis=0, out=pair[1])
        rewards = np.take(_flat(self.rewards), flat)

        new_goals = self._sample_goals(rows[n_real:], envs[n_real:])  # HER's goal draw (SB3's)
        pairs["desired_goal"][:, n_real:] = new_goals  # in the observation and the next one
        assert self.env is not None, "HerReplayBuffer needs its VecEnv to compute relabelled rewards"
        relabelled = self.env.env_method(
            "compute_reward",
            pairs["achieved_goal"][1, n_real:],
            new_goals,
            [{} for _ in range(nb_virtual)],
            indices=[0],
        )[0]
        rewards[n_real:] = relabelled.astype(np.float32)

        if isinstance(env, ObsGoalNormalizer):  # element-wise: both halves in one call per key
            pairs = {key: env.normalize(key, pair) for key, pair in pairs.items()}
            obs = {key: pair[0] for key, pair in pairs.items()}
            next_obs = {key: pair[1] for key, pair in pairs.items()}
        else:
            obs = cast(dict[str, Any], self._normalize_obs({key: pair[0] for key, pair in pairs.items()}, env))
            next_obs = cast(dict[str, Any], self._normalize_obs({key: pair[1] for key, pair in pairs.items()}, env))
        # Only dones that are not time-limit ends (SB3's handle_timeout_termination).
        dones = np.take(_flat(self.dones), flat) * (1 - np.take(_flat(self.timeouts), flat))
        # Every array here is this batch's own: torch may take it without a copy.
        tensor = th.from_numpy if self.device.type == "cpu" else lambda a: self.to_torch(a, copy=False)
        return DictReplayBufferSamples(
            observations={key: tensor(value) for key, value in obs.items()},
            actions=tensor(np.take(_flat(self.actions), flat, axis=0)),
            next_observations={key: tensor(value) for key, value in next_obs.items()},
            dones=tensor(dones).reshape(-1, 1),
            rewards=tensor(self._normalize_reward(rewards.reshape(-1, 1), env)),
        )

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
