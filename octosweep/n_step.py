"""n-step returns over the episodes of a HER replay buffer (``agent.n_step`` > 1).

A sampled transition's target spans it and the next ``n_step - 1`` transitions of its
episode (fewer where the episode ends first): the rewards of those steps, recomputed with
the transition's HER goal for relabelled rows, discounted and summed, the next observation
of the last step, and ``gamma ** steps`` (SB3's ``discounts``) for the bootstrap.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np

# The env's reward for reaching ``achieved`` when the goal was ``goals``, row by row (float32).
RewardFunction = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Windows(NamedTuple):
    """The n-step windows of a batch: buffer rows (batch, n_step), how many of them are in
    the episode (``steps``, at least 1), and the last of those (``last``)."""

    rows: np.ndarray
    steps: np.ndarray
    last: np.ndarray


class NStepReturns:
    """The n-step return of each sampled transition, from a buffer's ``(buffer_size, n_envs)``
    arrays (SB3's layout, rows wrapping at ``buffer_size``)."""

    def __init__(self, n_step: int, gamma: float) -> None:
        if n_step < 1:
            raise ValueError(f"n_step must be at least 1, not {n_step}")
        self.n_step, self.gamma = int(n_step), float(gamma)

    def windows(self, rows: np.ndarray, envs: np.ndarray, ep_start: np.ndarray, ep_length: np.ndarray) -> Windows:
        """The rows of each sampled transition's window: it and the ``n_step - 1`` transitions
        after it, cut at its episode's end (``ep_start``/``ep_length``: every sampled episode
        has ended)."""
        buffer_size = len(ep_start)
        offsets = (rows - ep_start[rows, envs]) % buffer_size
        steps = np.minimum(self.n_step, ep_length[rows, envs] - offsets)
        rows_ahead = (rows[:, None] + np.arange(self.n_step)) % buffer_size
        return Windows(rows_ahead, steps, rows_ahead[np.arange(len(rows)), steps - 1])

    def returns(
        self,
        window: Windows,
        envs: np.ndarray,
        rewards: np.ndarray,
        achieved_goals: np.ndarray,
        n_real: int,
        new_goals: np.ndarray,
        reward: RewardFunction,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Each transition's discounted reward sum over its window, and gamma ** (its steps).

        The first ``n_real`` transitions sum the stored ``rewards``; the others (relabelled,
        one HER goal each in ``new_goals``) the rewards of their own steps recomputed with
        that goal by ``reward``, from the ``achieved_goals`` after each step (the buffer's
        next observations').
        """
        n_step = self.n_step
        rows, envs_ahead = window.rows, np.broadcast_to(envs[:, None], window.rows.shape)
        step_rewards = rewards[rows, envs_ahead].astype(np.float32)
        achieved = achieved_goals[rows[n_real:], envs_ahead[n_real:]]
        goals = np.repeat(new_goals[:, None], n_step, axis=1)
        flat_shape = (-1, achieved.shape[-1])
        relabelled = reward(achieved.reshape(flat_shape), goals.reshape(flat_shape))
        step_rewards[n_real:] = relabelled.reshape(step_rewards[n_real:].shape)
        inside = np.arange(n_step) < window.steps[:, None]
        powers = self.gamma ** np.arange(n_step, dtype=np.float32)
        total = (step_rewards * powers * inside).sum(axis=1, dtype=np.float32)
        return total, (self.gamma**window.steps).astype(np.float32)
