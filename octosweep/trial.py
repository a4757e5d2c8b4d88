"""The job side of an Optuna sweep: report each epoch to the trial the sweeper created.

The Optuna sweeper (``hydra/sweeper=optuna``) gives every job its trial's identity as the
overrides ``trial.storage``, ``trial.study_name`` and ``trial.number`` (octosweep.jobs).
The pruner must be the same in the job as in the sweeper, so the sweeper stores its spec in
the study's user attributes and :func:`open_trial` rebuilds it from there.

A trial runs its parameters as several *members*, one job each: every seed of
``hydra.sweeper.seeds_per_trial``, on every variant of ``hydra.sweeper.variants`` (tasks,
say). The pruner judges the members as a group: every job publishes its per-epoch test
success on the trial (a system attribute per member, ``trial.member`` tells the job which),
and the trial's intermediate value at epoch e is the aggregate (median, mean, min or IQM, as
the sweeper says; per variant first, then over the variants, with ``variant_aggregate``) of
all its members' values at e, reported by whichever member completes the set. A member
that has ended (solved and stopped, or finished) counts with its last value from then on.
Once the pruner cuts the trial, every member still running stops at its next epoch.
"""

from __future__ import annotations

import math
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Mapping, Sequence

import optuna

from octosweep.jobs import (
    MEMBER_ATTR_PREFIX,
    MEMBERS_ATTR,
    PRUNER_ATTR,
    TRIAL_NUMBER_KEY,
    TRIAL_STORAGE_KEY,
    TRIAL_STUDY_KEY,
    build_pruner,
    member_attr,
)
from octosweep.member_aggregate import TrialAggregate
from octosweep.objective import cost
from octosweep.run_files import EpochRecord
from octosweep.storage import open_storage

# Trial system attribute: the epoch at which the pruner cut the trial.
PRUNED_AT_ATTR = "octosweep.pruned_at"


class TrialReporter:
    """Publishes one member's per-epoch test success on its Optuna trial and asks the pruner
    about the trial's members together."""

    def __init__(
        self,
        trial: optuna.Trial,
        storage: optuna.storages.BaseStorage,
        member: int,
        n_members: int,
        how: TrialAggregate | None = None,
        step_unit: str = "epoch",
        step_size: float = 1.0,
        run: str | None = None,
    ) -> None:
        self.trial = trial
        # The run this member trains: the study's budget counts each run once, however many
        # trials publish it (a re-queued trial, or params asked twice, find a run done).
        self.run = run or f"trial {trial.number}, member {member}"
        self.member, self.n_members, self.how = int(member), int(n_members), how or TrialAggregate()
        self.step_unit, self.step_size = step_unit, float(step_size)
        self._storage = storage  # the trial's own: members publish through system attributes
        self._values: list[float] = []
        self._cpu_s = 0.0  # what this member's run has cost so far (the study's budget counts it)

    @property
    def number(self) -> int:
        return self.trial.number

    def best_value(self) -> float | None:
        """The study's best value so far (its finished trials'), or None before the first."""
        try:
            return float(self.trial.study.best_value)
        except ValueError:  # no complete trial yet
            return None

    def publish(self, records: Sequence[EpochRecord], done: bool = False) -> None:
        """This member's curve (:meth:`curve`) and cost up to its newest epoch: a resumed or
        finished run states its past."""
        if records:
            self._cpu_s = float(records[-1].cpu_s)
        self._publish(self.curve(records, ended=done), done)

    def _publish(self, values: Sequence[float], done: bool) -> None:
        self._values = [float(v) for v in values]
        entry: dict[str, Any] = {
            "values": self._values, "done": bool(done), "cpu_s": self._cpu_s, "run": self.run, "at": time.time()
        }  # fmt: skip
        self._storage.set_trial_system_attr(self.trial._trial_id, member_attr(self.member), entry)

    def curve(self, records: Sequence[EpochRecord], ended: bool = False) -> list[float]:
        """The member's value at each pruner step its epochs have completed: each epoch's
        test success, or, with a cost as the step, the test success of the last epoch that
        ended within k x step_size at step k (0 before the first).

        ``ended``: the run has stopped (solved, or at its budget), so the step its last epoch
        fell in is complete too, with that epoch's value: a run never reaches that step's end,
        and without it a run solved between two steps would stand for its trial with its value
        before it solved."""
        if self.step_unit == "epoch":
            return [r.test_success for r in records]
        if not records:
            return []
        values, last = [], -1
        for k in range(1, int(cost(records[-1], self.step_unit) // self.step_size) + 1):
            while last + 1 < len(records) and cost(records[last + 1], self.step_unit) <= k * self.step_size:
                last += 1
            values.append(records[last].test_success if last >= 0 else 0.0)
        if ended and cost(records[-1], self.step_unit) > len(values) * self.step_size:
            values.append(records[-1].test_success)
        return values

    def report_records(self, records: Sequence[EpochRecord]) -> None:
        """Report every step that the newest of ``records`` completed (:meth:`report`); an
        epoch that completed none still publishes its cost."""
        if records:
            self._cpu_s = float(records[-1].cpu_s)
        values = self.curve(records)
        if len(values) == len(self._values):
            self._publish(self._values, done=False)
        for step in range(len(self._values) + 1, len(values) + 1):
            self.report(step, values[step - 1])

    def finish(self, records: Sequence[EpochRecord]) -> None:
        """This member's run has ended after ``records``: its last epoch's value stands for
        it at every later step."""
        self.publish(records, done=True)

    def report(self, epoch: int, value: float) -> None:
        """Record ``value`` as this member's test success at step ``epoch`` (1, 2, ...); raise
        ``optuna.TrialPruned`` if the pruner cuts the trial, now or earlier through another member.

        A NaN is recorded as such (the pruner treats it as the worst value) rather than
        dropped, so that a diverging run is pruned instead of looking unobserved.
        """
        self._publish([*self._values[: epoch - 1], float(value)], done=False)
        frozen = self._storage.get_trial(self.trial._trial_id)
        if PRUNED_AT_ATTR not in frozen.system_attrs:
            group = group_values(frozen.system_attrs, self.n_members, epoch)
            if group is not None and epoch not in frozen.intermediate_values:
                self.trial.report(self.how(group), step=int(epoch))
                if self.trial.should_prune():
                    self._storage.set_trial_system_attr(self.trial._trial_id, PRUNED_AT_ATTR, int(epoch))
            frozen = self._storage.get_trial(self.trial._trial_id)
        if PRUNED_AT_ATTR in frozen.system_attrs:
            at = frozen.system_attrs[PRUNED_AT_ATTR]
            shown = frozen.intermediate_values.get(at, math.nan)
            raise optuna.TrialPruned(
                f"trial {self.number} pruned at epoch {at} ({self.how} of its {self.n_members} member(s) {shown:.4g})"
            )


def group_values(system_attrs: Mapping[str, Any], n_members: int, epoch: int) -> list[float] | None:
    """Every member's test success at ``epoch`` (a member that ended counts with its last
    value), or None while some member has not got that far."""
    values = []
    for member in range(n_members):
        entry = system_attrs.get(member_attr(member))
        if entry is None or not entry["values"]:
            return None
        if len(entry["values"]) >= epoch:
            values.append(float(entry["values"][epoch - 1]))
        elif entry["done"]:
            values.append(float(entry["values"][-1]))
        else:
            return None
    return values


def member_entries(system_attrs: Mapping[str, Any]) -> dict[str, Mapping[str, Any]]:
    """What each member of a trial has published (values, done, cpu_s, run, at: when, in
    seconds since the epoch), by its system attribute's name."""
    return {
        key: entry
        for key, entry in system_attrs.items()
        if key.startswith(MEMBER_ATTR_PREFIX) and isinstance(entry, Mapping)
    }


def member_costs(system_attrs: Mapping[str, Any], number: int = -1) -> dict[str, float]:
    """CPU seconds each of trial ``number``'s members has published so far, by the run it
    trains (a member that did not say which: by trial and member)."""
    return {
        str(entry.get("run") or f"trial {number}, {key}"): float(entry.get("cpu_s", 0.0))
        for key, entry in member_entries(system_attrs).items()
    }


def trial_cpu_s(system_attrs: Mapping[str, Any]) -> float:
    """CPU seconds a trial's members' runs have spent so far."""
    return sum(member_costs(system_attrs).values())


def trials_wall_s(trials: Sequence[optuna.trial.FrozenTrial], now: datetime) -> float:
    """Seconds in which at least one of a study's ``trials`` ran: the union of their spans, a
    trial still running ending ``now`` (naive local times, as Optuna's). The pause between
    the sessions of a resumed study is not in it: a failed trial ends when its members last
    published, since one orphaned by a killed sweeper is failed only when the study resumes."""
    total, reached = 0.0, None
    for start, stop in sorted((t.datetime_start, _trial_end(t, now)) for t in trials if t.datetime_start):
        start = start if reached is None else max(start, reached)
        if stop > start:
            total, reached = total + (stop - start).total_seconds(), stop
    return total


def _trial_end(trial: optuna.trial.FrozenTrial, now: datetime) -> datetime:
    end = trial.datetime_complete or now
    published = [entry["at"] for entry in member_entries(trial.system_attrs).values() if "at" in entry]
    if trial.state != optuna.trial.TrialState.FAIL or not published:
        return end
    return max(trial.datetime_start or end, min(end, datetime.fromtimestamp(max(published))))


def open_trial(trial_cfg: Mapping[str, Any] | None, run: str | Path | None = None) -> TrialReporter | None:
    """Attach this job (training the run in ``run``) to the sweeper's trial named by
    ``trial_cfg``; None outside an Optuna sweep. A job without ``trial.member`` is its
    trial's only member."""
    if trial_cfg is None or trial_cfg.get("storage") is None:
        return None
    if trial_cfg.get("study_name") is None or trial_cfg.get("number") is None:
        raise ValueError(f"{TRIAL_STORAGE_KEY} is set but {TRIAL_STUDY_KEY} or {TRIAL_NUMBER_KEY} is null")
    storage = open_storage(str(trial_cfg["storage"]), TRIAL_STORAGE_KEY)
    name, number = str(trial_cfg["study_name"]), int(trial_cfg["number"])
    trial_id = storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(name), number)
    study = optuna.load_study(study_name=name, storage=storage)
    study.pruner = build_pruner(study.user_attrs.get(PRUNER_ATTR))
    spec = study.user_attrs.get(PRUNER_ATTR) or {}
    steps = {"step_unit": spec.get("step_unit", "epoch"), "step_size": spec.get("step_size", 1.0)}
    members = study.user_attrs.get(MEMBERS_ATTR) or {"members": [""], "aggregate": "median"}
    member = trial_cfg.get("member")
    trial = optuna.trial.Trial(study, trial_id)
    where = None if run is None else str(Path(run).absolute())
    if member is None:
        return TrialReporter(trial, storage, 0, 1, TrialAggregate(members["aggregate"]), **steps, run=where)
    how = TrialAggregate(members["aggregate"], members.get("variant_aggregate"), tuple(members.get("variants") or ()))
    return TrialReporter(trial, storage, int(member), len(members["members"]), how, **steps, run=where)
