"""Pruners of our own, beside Optuna's (octosweep.jobs.build_pruner builds them from a spec)."""

from __future__ import annotations

import math

import optuna
from optuna.trial import FrozenTrial

from octosweep.jobs import MEMBERS_ATTR, member_attr


class FloorPruner(optuna.pruners.BasePruner):
    """``inner``, and also a cut for a trial none of whose members has shown more than
    ``floor`` by ``step``.

    With a sparse success signal every early value is 0, and Hyperband and the median pruner
    promote ties: until some trial shows success at a rung, a trial that shows none there runs
    on to its end. The floor says what no trial worth finishing can still show by ``step``.
    It asks what the members have shown so far, not what the trial's value is at the step:
    a trial as good as its worst task (``hydra.sweeper.variant_aggregate: min``) is at 0
    until both tasks show success, and a member's success flickers before it holds.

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
        variant_due = self.variant_step is not None and last >= self.variant_step
        if last >= self.step or variant_due:
            best = self._best_shown(study, trial, last).values()
            if (last >= self.step and max(best) <= self.floor) or (variant_due and min(best) <= self.floor):
                return True
        return self.inner.prune(study, trial)

    def _best_shown(self, study: optuna.Study, trial: FrozenTrial, step: int) -> dict[str, float]:
        """The best value each variant's members have published up to ``step`` (one variant,
        "", where the study names none; NaNs are no value), or, for a trial that its jobs
        report to directly, its own values."""
        members = study.user_attrs.get(MEMBERS_ATTR) or {}
        variants = members.get("variants") or [""] * len(members.get("members") or [""])
        entries = [trial.system_attrs.get(member_attr(m)) for m in range(len(variants))]
        if not any(entries):
            entries, variants = (
                [{"values": [trial.intermediate_values.get(k, math.nan) for k in range(1, step + 1)]}],
                [],
            )
        best: dict[str, float] = {}
        for member, entry in enumerate(entries):
            variant = variants[member] if member < len(variants) else ""
            shown = [v for v in (entry or {"values": []})["values"][:step] if not math.isnan(v)]
            best[variant] = max(best.get(variant, -math.inf), *shown, -math.inf)
        return best
