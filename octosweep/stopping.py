"""Why a run stops: one :class:`Stopper` asks its rules after every epoch.

The rules are small and independent, each with one question about the epochs so far:
:class:`EpochLimit` (all ``epochs`` ran), :class:`SolvedRule` (``stop.threshold`` held for
``stop.patience`` epochs), :class:`CostBudget` (``stop.max_cost`` spent), :class:`BeatBest`
(``stop.beat_best`` times the best trial's time to solve spent) and :class:`TrialPruning`
(the Optuna trial's pruner cuts the trial). A preemption is the one reason that comes from
outside the epochs (:class:`octosweep.preemption.PreemptionGuard`), and the loop records it
as :attr:`StopReason.preempted`.

Every rank sees the same records (rank-summed costs, rank-averaged success), but only rank 0
holds the trial: the rules that ask it are decided there, and the stopper tells the others.
"""

from __future__ import annotations

from enum import Enum
from typing import Sequence

import numpy as np
import optuna
from omegaconf import DictConfig

from octosweep.config import plain
from octosweep.distributed import Comm
from octosweep.objective import cost, solved_at
from octosweep.run_files import EpochRecord
from octosweep.trial import TrialReporter


class StopReason(str, Enum):
    """What ended a run (``result.json``'s ``stop_reason``; ``preempted`` is never written there:
    a preempted run is not over)."""

    epochs = "epochs"
    solved = "solved"
    max_cost = "max_cost"
    beat_best = "beat_best"
    pruned = "pruned"
    preempted = "preempted"


class EpochLimit:
    """All ``epochs`` epochs ran."""

    def __init__(self, epochs: int) -> None:
        self.epochs = int(epochs)

    def met(self, records: Sequence[EpochRecord]) -> bool:
        return len(records) > 0 and records[-1].epoch >= self.epochs


class SolvedRule:
    """Test success at or above ``threshold`` for ``patience`` epochs in a row (off: None)."""

    def __init__(self, threshold: float | None, patience: int) -> None:
        self.threshold, self.patience = threshold, int(patience)

    def met(self, records: Sequence[EpochRecord]) -> bool:
        return self.threshold is not None and solved_at(records, self.threshold, self.patience) is not None


class CostBudget:
    """The run has cost ``max_cost`` in ``unit`` (off: None)."""

    def __init__(self, max_cost: float | None, unit: str) -> None:
        self.max_cost, self.unit = max_cost, unit

    def met(self, records: Sequence[EpochRecord]) -> bool:
        return self.max_cost is not None and bool(records) and cost(records[-1], self.unit) >= self.max_cost


class BeatBest:
    """Still unsolved at ``factor`` times the best trial's time to solve (in ``unit``): past
    that it can no longer help its trial beat the best one. Off without a trial or a factor."""

    def __init__(self, factor: float | None, unit: str, reporter: TrialReporter | None) -> None:
        self.factor, self.unit, self.reporter = factor, unit, reporter

    def met(self, records: Sequence[EpochRecord]) -> bool:
        if self.factor is None or self.reporter is None or not records:
            return False
        best = self.reporter.best_value()  # minus the best time to solve
        return best is not None and best < 0 and cost(records[-1], self.unit) >= self.factor * -best


class TrialPruning:
    """Reports the test success of each pruner step (an epoch, or a unit of cost) the run
    completed to the Optuna trial; met when its pruner cuts it.
    Never after the last epoch: the run is complete then, whatever the pruner says."""

    def __init__(self, reporter: TrialReporter | None) -> None:
        self.reporter = reporter

    def met(self, records: Sequence[EpochRecord], last: bool) -> bool:
        if self.reporter is None:
            return False
        try:
            self.reporter.report_records(records)
        except optuna.TrialPruned:
            return not last
        return False


class Stopper:
    """Decides, after every epoch (and at a resume), whether and why the run ends."""

    def __init__(self, cfg: DictConfig, comm: Comm, reporter: TrialReporter | None) -> None:
        unit = plain(cfg.objective.unit)
        self.comm = comm
        self.epoch_limit = EpochLimit(cfg.epochs)
        self.solved = SolvedRule(cfg.stop.threshold, cfg.stop.patience)
        # Rank 0's rules: rank 0 holds the trial.
        self.rank0_rules: dict[StopReason, CostBudget | BeatBest] = {
            StopReason.max_cost: CostBudget(cfg.stop.max_cost, unit),
            StopReason.beat_best: BeatBest(cfg.stop.beat_best, unit, reporter),
        }
        self.pruning = TrialPruning(reporter)

    def at_start(self, records: Sequence[EpochRecord]) -> StopReason | None:
        """Why a resumed run is over before it trains on (a run killed after its last epoch),
        or None; the trial is not asked again about epochs it has seen."""
        return self._limits(records)

    def after_epoch(self, records: Sequence[EpochRecord]) -> StopReason | None:
        """Why the run ends after the newest of ``records``, or None: it goes on."""
        reason = self._limits(records)
        last = reason is not None
        pruned = self.comm.rank == 0 and self.pruning.met(records, last)
        return StopReason.pruned if self._agreed(float(pruned)) else reason

    def _limits(self, records: Sequence[EpochRecord]) -> StopReason | None:
        if self.solved.met(records):
            return StopReason.solved
        verdict = 0.0  # the index + 1 of rank 0's rule that is met
        if self.comm.rank == 0:
            verdict = next((i + 1.0 for i, rule in enumerate(self.rank0_rules.values()) if rule.met(records)), 0.0)
        verdict = self._agreed(verdict)
        if verdict:
            return list(self.rank0_rules)[int(verdict) - 1]
        return StopReason.epochs if self.epoch_limit.met(records) else None

    def _agreed(self, value: float) -> float:
        """Rank 0's ``value`` on every rank (the others pass 0)."""
        return float(self.comm.allreduce_sum(np.array([value]))[0])
