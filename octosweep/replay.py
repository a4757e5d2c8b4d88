"""The replay buffer: stable-baselines3's ``HerReplayBuffer`` with n-step returns, its own
normaliser and a cheaper ``sample``.

SB3 finds the transitions it may sample by scanning the episode lengths of the whole
preallocated buffer on every batch: at the thesis's 1e6 transitions that scan costs more
than relabelling the batch. Only ``add`` changes which transitions are valid, so their list
is kept until the next ``add`` (until the buffer wraps it spans only rows ``[0, pos)``).

SB3 then gathers, normalises and converts the real and the relabelled part of a batch
apart and concatenates them. :meth:`NStepHerReplayBuffer.sample` gathers the batch once
(each key's observations and next observations side by side), relabels its virtual rows in
place with SB3's own goal sampler, normalises each key once and hands the arrays to torch
without copying. It draws the same random numbers in the same order as SB3's ``sample`` and
returns the same batch (the same rows, real ones first, the same values bit for bit);
tests/test_fast_paths.py checks that against SB3's own code. With ``n_step`` > 1 the
targets are n-step returns (octosweep/n_step.py).

The buffer normalises its batches with the normaliser it was made with (``normalizer``,
passed through SB3's ``replay_buffer_kwargs``); SB3's ``env`` argument of ``sample``, a
``VecNormalize``, takes its place where given.

Its checkpoint state (:meth:`~NStepHerReplayBuffer.state_dict`) is a list of chunks,
octosweep/replay_chunks.py's.
"""

from __future__ import annotations

from typing import Any, Protocol, cast

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize
from stable_baselines3.her import HerReplayBuffer

from octosweep.n_step import NStepReturns
from octosweep.replay_chunks import check_replay_state, replay_columns, replay_state, write_replay_state


class BatchNormalizer(Protocol):
    """What normalises a sampled batch: the two methods of SB3's ``VecNormalize`` that its
    buffers call (octosweep.normalizer.ObsGoalNormalizer has them). Element-wise, so that a
    key's observations and next observations, stacked, are normalised in one call."""

    def normalize_obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...

    def normalize_reward(self, reward: np.ndarray) -> np.ndarray: ...


def _flat(array: np.ndarray) -> np.ndarray:
    """A ``(buffer_size, n_envs, ...)`` array as one row per transition (a view)."""
    return array.reshape(array.shape[0] * array.shape[1], *array.shape[2:])


class NStepHerReplayBuffer(HerReplayBuffer):
    """SB3's ``HerReplayBuffer`` whose batches may hold n-step returns (``n_step`` > 1,
    discounted by ``gamma``, with SB3's ``discounts``), normalised by the buffer's own
    ``normalizer``; its sampling cost grows with the batch, not with the buffer.

    Named as SB3 names its ``NStepReplayBuffer``: a HER buffer of n-step returns (one-step
    ones with the default ``n_step`` 1).
    """

    _valid: np.ndarray | None = None  # flat indices (row * n_envs + env) of sampleable transitions
    added = 0  # rows added since the buffer was made or reset: where its stream is
    _empty = True  # no row written yet: nothing to clear before a load

    def __init__(
        self, *args, n_step: int = 1, gamma: float = 0.99, normalizer: BatchNormalizer | None = None, **kwargs
    ) -> None:
        super().__init__(*args, **kwargs)
        if n_step > 1 and self.copy_info_dict:
            raise NotImplementedError("n-step returns relabel without the info dicts that copy_info_dict keeps")
        self.n_step, self.gamma = int(n_step), float(gamma)
        self.n_step_returns = NStepReturns(self.n_step, self.gamma) if self.n_step > 1 else None
        self.normalizer = normalizer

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

    # --- checkpoint state (octosweep.replay_chunks) -----------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The buffer's content as tensors and plain values, for ``torch.save``: one chunk of
        the filled rows, as tensors over the arrays' own memory (nothing is copied)."""
        return replay_state(self, self.added)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` gave, or the same buffer as a longer list of chunks;
        raises ``ValueError`` saying what does not fit (another buffer size, number of envs or
        observation space, chunks that do not add up to the buffer)."""
        pos, full, added = check_replay_state(self, state)
        if not self._empty:  # written or loaded into before: rows past the new fill must be empty again
            self._clear()
        self._empty = False
        write_replay_state(self, state)
        self.pos, self.full, self.added = pos, full, added
        self._valid = None

    def _clear(self) -> None:
        for array in replay_columns(self).values():
            array[:] = 0
        self._current_ep_start[:] = 0
        self.pos, self.full, self.added = 0, False, 0

    # --- sampling -------------------------------------------------------------------------

    def valid_indices(self) -> np.ndarray:
        """What SB3's ``sample`` computes as ``valid_indices``, kept until the next ``add``."""
        if self._valid is None:
            lengths = self.ep_length if self.full else self.ep_length[: self.pos]
            self._valid = np.flatnonzero(lengths > 0)
        return self._valid

    def _normalizer_for(self, env: VecNormalize | None) -> BatchNormalizer | None:
        """SB3's ``env`` where given, else the buffer's own normaliser (None: raw values)."""
        return self.normalizer if env is None else cast(BatchNormalizer, env)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> DictReplayBufferSamples:  # type: ignore[override]
        """A batch of ``batch_size`` transitions, HER-relabelled, normalised by the buffer's
        normaliser (or by ``env``, SB3's ``VecNormalize``, where given)."""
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
        n_step = self.n_step_returns
        window = None if n_step is None else n_step.windows(rows, envs, self.ep_start, self.ep_length)
        last = flat if window is None else window.last * self.n_envs + envs
        # Each key's observations and next observations, gathered into one array [obs, next].
        pairs = {}
        for key, value in self.observations.items():
            pair = pairs[key] = np.empty((2, batch_size, *value.shape[2:]), dtype=value.dtype)
            np.take(_flat(value), flat, axis=0, out=pair[0])
            np.take(_flat(self.next_observations[key]), last, axis=0, out=pair[1])

        new_goals = self._sample_goals(rows[n_real:], envs[n_real:])  # HER's goal draw (SB3's)
        pairs["desired_goal"][:, n_real:] = new_goals  # in the observation and the next one
        discounts = None
        if n_step is None or window is None:
            rewards = np.take(_flat(self.rewards), flat)
            rewards[n_real:] = self._relabelled_rewards(pairs["achieved_goal"][1, n_real:], new_goals)
        else:
            achieved = self.next_observations["achieved_goal"]
            rewards, discounts = n_step.returns(
                window, envs, self.rewards, achieved, n_real, new_goals, self._relabelled_rewards
            )
        dones = np.take(_flat(self.dones), last) * (1 - np.take(_flat(self.timeouts), last))

        rewards = rewards.reshape(-1, 1)
        normalizer = self._normalizer_for(env)
        if normalizer is not None:  # element-wise: both halves in one call per key
            pairs = normalizer.normalize_obs(pairs)
            rewards = normalizer.normalize_reward(rewards).astype(np.float32)
        # Every array here is this batch's own: torch may take it without a copy.
        tensor = th.from_numpy if self.device.type == "cpu" else lambda a: self.to_torch(a, copy=False)
        return DictReplayBufferSamples(
            observations={key: tensor(pair[0]) for key, pair in pairs.items()},
            actions=tensor(np.take(_flat(self.actions), flat, axis=0)),
            next_observations={key: tensor(pair[1]) for key, pair in pairs.items()},
            # Only dones that are not time-limit ends (SB3's handle_timeout_termination).
            dones=tensor(dones).reshape(-1, 1),
            rewards=tensor(rewards),
            discounts=None if discounts is None else tensor(discounts.reshape(-1, 1)),
        )

    def _relabelled_rewards(self, achieved: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """The env's reward for reaching ``achieved`` when the goal was ``goals`` (row by row)."""
        assert self.env is not None, "HerReplayBuffer needs its VecEnv to compute relabelled rewards"
        rewards = self.env.env_method("compute_reward", achieved, goals, [{} for _ in range(len(goals))], indices=[0])
        return rewards[0].astype(np.float32)

    def _sb3_sample(self, batch_size: int, env: VecNormalize | None = None) -> DictReplayBufferSamples:
        """SB3's own ``sample``, shown only the filled rows until the buffer wraps, normalised
        as :meth:`sample` normalises."""
        # SB3 calls only the two methods of BatchNormalizer on what it takes as its VecNormalize.
        normalizer = cast("VecNormalize | None", self._normalizer_for(env))
        if self.full:
            return super().sample(batch_size, normalizer)
        capacity_lengths = self.ep_length
        self.ep_length = capacity_lengths[: self.pos]  # a view: SB3's writes still land in place
        try:
            return super().sample(batch_size, normalizer)
        finally:
            self.ep_length = capacity_lengths
