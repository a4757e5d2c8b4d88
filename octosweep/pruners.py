"""Pruners of our own, beside Optuna's (octosweep.jobs.build_pruner builds them from a spec)."""

from __future__ import annotations

import optuna
from optuna.trial import FrozenTrial


class FloorPruner(optuna.pruners.BasePruner):
    """``inner``, and also a cut for a trial whose value at a step from ``step`` on is at or
    below ``floor``.

    With a sparse success signal every early value is 0, and Hyperband and the median pruner
    promote ties: until some trial shows success at a rung, a trial that shows none there runs
    on to its end. The floor says what no trial worth finishing can still show by ``step``.
    """

    def __init__(self, inner: optuna.pruners.BasePruner, floor: float, step: int) -> None:
        self.inner, self.floor, self.step = inner, floor, step

    def prune(self, study: optuna.Study, trial: FrozenTrial) -> bool:
        last = trial.last_step
        if last is not None and last >= self.step and trial.intermediate_values[last] <= self.floor:
            return True
        return self.inner.prune(study, trial)
