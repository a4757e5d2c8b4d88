"""The number a run hands to a sweeper: higher is better for every named objective."""

from __future__ import annotations

import math
from typing import Sequence

from octosweep.rundir import EpochRecord


def objective(records: Sequence[EpochRecord], name: str, threshold: float) -> float:
    """``last5_mean``: mean test success over the last 5 epochs; ``auc``: mean test success
    over all epochs (area under the success curve per epoch); ``time_to_threshold``: minus
    the wall seconds until test success first reached ``threshold`` (-inf if it never did)."""
    if not records:
        return float("nan")
    success = [r.test_success for r in records]
    if name == "last5_mean":
        return sum(success[-5:]) / len(success[-5:])
    if name == "auc":
        return sum(success) / len(success)
    if name == "time_to_threshold":
        reached = [r.wall_s for r in records if r.test_success >= threshold]
        return -reached[0] if reached else -math.inf
    raise ValueError(f"objective.name must be last5_mean, auc or time_to_threshold, got {name!r}")
