"""The replay buffer: stable-baselines3's ``HerReplayBuffer``, sampled from its filled part.

SB3 finds the transitions it may sample by scanning the episode lengths of the whole
preallocated buffer on every batch: at the thesis's 1e6 transitions that scan costs more
than relabelling the batch. Until the buffer wraps, only rows ``[0, pos)`` can hold finished
episodes, so :meth:`sample` shows SB3 just those rows; everything else is SB3's own code.
"""

from __future__ import annotations

from stable_baselines3.common.buffers import DictReplayBufferSamples
from stable_baselines3.her import HerReplayBuffer


class FilledHerReplayBuffer(HerReplayBuffer):
    """``HerReplayBuffer`` whose sampling cost grows with what it holds, not its capacity."""

    def sample(self, batch_size: int, env=None) -> DictReplayBufferSamples:  # type: ignore[override]
        if self.full:
            return super().sample(batch_size, env)
        capacity_lengths = self.ep_length
        self.ep_length = capacity_lengths[: self.pos]  # a view: SB3's writes still land in place
        try:
            return super().sample(batch_size, env)
        finally:
            self.ep_length = capacity_lengths
