"""Memory for the policies: each agent's last k observation frames, as one observation.

The thesis's future work asks for memory (5.4.5) so that a policy can navigate maps it never
saw. sb3-contrib's recurrent policies are on-policy (RecurrentPPO) and SB3's HER replay
stores one observation per step, so the off-policy HER agents get memory the way Atari agents
do: a stack of the last k frames, which the replay stores, relabels and samples as it stores
any observation. The goals are not stacked: HER's rewards are computed on them.
"""

from __future__ import annotations

import numpy as np


class FrameStack:
    """The last ``k`` frames (observation vectors of ``m`` values) of each of n agents, oldest
    first; an episode's first frame fills the whole stack."""

    def __init__(self, k: int, m: int) -> None:
        self.k, self.m = k, m
        self.frames = np.zeros((0, k, m), dtype=np.float32)

    def _fit(self, n: int) -> None:
        if len(self.frames) != n:  # a task's batch size is fixed: this happens once
            self.frames = np.zeros((n, self.k, self.m), dtype=np.float32)

    def restart(self, indices: np.ndarray, frame: np.ndarray) -> None:
        """New episodes of agents ``indices``: their stacks hold ``k`` copies of their frame
        (rows of ``frame``, (n, m) or (m,) for one agent)."""
        frame = frame.reshape(-1, self.m)
        self._fit(len(frame))
        self.frames[indices] = frame[indices, None, :]

    def push(self, indices: np.ndarray, frame: np.ndarray) -> None:
        """Agents ``indices`` stepped: their oldest frame drops out and ``frame``'s row comes in."""
        frame = frame.reshape(-1, self.m)
        self._fit(len(frame))
        self.frames[indices, :-1] = self.frames[indices, 1:]
        self.frames[indices, -1] = frame[indices]

    def write(self, out: np.ndarray, indices: np.ndarray | None = None) -> None:
        """The stacks of agents ``indices`` (all if None) as rows of ``out`` ((n, k * m) or (k * m,))."""
        rows = out.reshape(len(self.frames), self.k * self.m)
        if indices is None:
            rows[:] = self.frames.reshape(len(self.frames), -1)
        else:
            rows[indices] = self.frames[indices].reshape(len(indices), -1)
