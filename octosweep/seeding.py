"""Seeds for the independent random streams of a run, derived from (seed, rank, ...)."""

from __future__ import annotations

import numpy as np

# Stream ids that keep the resets of test and evaluation episodes, and the per-epoch
# generators, apart from the training cycles' resets (which use the cycle number).
TEST_STREAM = 1 << 20
SEED_STREAM = 1 << 21
EVAL_STREAM = 1 << 22


def stream_seed(seed: int, *stream: int) -> int:
    """A 32-bit seed for one named stream, e.g. ``stream_seed(seed, epoch, cycle)``."""
    return int(np.random.SeedSequence([seed, *stream]).generate_state(1)[0])
