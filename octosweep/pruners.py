"""Pruners of our own, beside Optuna's (octosweep.jobs.build_pruner builds them from a spec)."""

from __future__ import annotations

import math

import optuna
from optuna.trial import FrozenTrial

from octosweep.jobs import MEMBERS_ATTR, member_attr


class FloorPruner(optuna.pruners.BasePruner):
    """``inner``, and also a cut for a trial whose value at a step from ``step`` on is at or
    below ``floor``.

    With a sparse success signal every early value is 0, and Hyperband and the median pruner
    promote ties: until some trial shows success at a rung, a trial that shows none there runs
    on to its end. The floor says what no trial worth finishing can still show by ``step``.

    ``variant_step``: also cut the trial from that step on once the members of any one of its
    variants (a task) have all shown at most ``floor`` at every step so far. A trial that
    solves an easy task quickly lifts its aggregate off the floor while its runs on the hard
    one, which the target needs solved too, run on to their budget.
    """

    def __init__(
        self, inner: optuna.pruners.BasePruner, floor: float, step: int, variant_step: int | None = None
    ) -> None:
        self.inner, self.floor, self.step, self.variant_step = inner, floor, step, variant_step

    def prune(self, study: optuna.Study, trial: FrozenTrial) -> bool:
        last = trial.last_step
        if last is None:
            return self.inner.prune(study, trial)
        if last >= self.step and trial.intermediate_values[last] <= self.floor:
            return True
        if (
            self.variant_step is not None
            and last >= self.variant_step
            and self._a_variant_shows_nothing(study, trial, last)
        ):
            return True
        return self.inner.prune(study, trial)

    def _a_variant_shows_nothing(self, study: optuna.Study, trial: FrozenTrial, step: int) -> bool:
        variants = (study.user_attrs.get(MEMBERS_ATTR) or {}).get("variants") or []
        best: dict[str, float] = {}
        for member, variant in enumerate(variants):
            entry = trial.system_attrs.get(member_attr(member)) or {"values": []}
            shown = [v for v in entry["values"][:step] if not math.isnan(v)]
            best[variant] = max(best.get(variant, -math.inf), *shown, -math.inf)
        return bool(best) and min(best.values()) <= self.floor
