"""Each stop rule alone, and the one Stopper that asks them (octosweep.stopping)."""

from __future__ import annotations

import logging

import pytest
from test_stop import compose_stop_cfg, records

from octosweep.distributed import LocalComm
from octosweep.monitors import EpochLog, ProgressBar
from octosweep.stopping import BeatBest, CostBudget, EpochLimit, SolvedRule, Stopper, StopReason, TrialPruning


class FakeTrial:
    """A trial reporter whose study's best value is ``best``."""

    def __init__(self, best: float | None = None) -> None:
        self.best = best

    def best_value(self) -> float | None:
        return self.best


def test_epoch_limit_and_solved_rule():
    assert not EpochLimit(3).met([]) and not EpochLimit(3).met(records(0, 0))
    assert EpochLimit(3).met(records(0, 0, 0))
    assert SolvedRule(0.9, 2).met(records(0.9, 0.95)) and not SolvedRule(0.9, 2).met(records(0.9, 0.5))
    assert not SolvedRule(None, 1).met(records(1.0))


def test_cost_budget_counts_in_its_unit():
    assert CostBudget(20, "updates").met(records(0, 0)) and not CostBudget(21, "updates").met(records(0, 0))
    assert CostBudget(2.4, "cpu_s").met(records(0, 0)) and not CostBudget(None, "cpu_s").met(records(0) * 9)


def test_beat_best_compares_with_the_best_trials_time_to_solve():
    assert not BeatBest(1.5, "updates", FakeTrial(best=None)).met(records(0) * 5)
    assert not BeatBest(1.5, "updates", FakeTrial(best=-14.0)).met(records(0, 0))  # 20 < 21
    assert BeatBest(1.5, "updates", FakeTrial(best=-12.0)).met(records(0, 0))  # 20 >= 18
    assert not BeatBest(None, "updates", FakeTrial(best=-1.0)).met(records(0, 0))


def real_reporter(tmp_path, prune_from: int | None = None, step_unit: str = "epoch", step_size: float = 1.0):
    """A TrialReporter on a real SQLite study whose pruner cuts from step ``prune_from`` on."""
    import optuna

    from octosweep.trial import TrialReporter

    class CutFrom(optuna.pruners.BasePruner):
        def prune(self, study, trial) -> bool:
            step = trial.last_step
            return prune_from is not None and step is not None and step >= prune_from

    tmp_path.mkdir(parents=True, exist_ok=True)
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'study.db'}")
    study = optuna.create_study(storage=storage, pruner=CutFrom())
    return TrialReporter(study.ask(), storage, 0, 1, step_unit=step_unit, step_size=step_size)


def test_trial_pruning_reports_every_epoch_and_cuts_only_before_the_last(tmp_path):
    reporter = real_reporter(tmp_path, prune_from=2)
    rs = records(0.1, 0.2)
    assert not TrialPruning(reporter).met(rs[:1], last=False)
    assert TrialPruning(reporter).met(rs, last=False)
    assert not TrialPruning(reporter).met(rs, last=True)
    assert reporter.trial.study.trials[0].intermediate_values == {1: 0.1, 2: 0.2}
    assert not TrialPruning(None).met(rs, last=False)


def test_pruner_steps_in_cost_count_the_same_cost_whatever_an_epoch_costs(tmp_path):
    # records(): epoch e has cost 10 e updates; steps of 25 updates.
    reporter = real_reporter(tmp_path, step_unit="updates", step_size=25)
    rs = records(0.1, 0.2, 0.3, 0.4, 0.5, 0.6)
    assert reporter.curve(rs[:1]) == [] and reporter.curve(rs[:2]) == []  # 20 updates: no step done
    assert reporter.curve(rs[:3]) == [0.2]  # step 1 (25 updates): the epoch that ended at 20
    assert reporter.curve(rs) == [0.2, 0.5]  # step 2 (50): the epoch that ended at 50
    reporter.report_records(rs[:3])
    reporter.report_records(rs)
    assert reporter.trial.study.trials[0].intermediate_values == {1: 0.2, 2: 0.5}
    # A run whose first epoch costs more than a step counts 0 until it ends.
    big = real_reporter(tmp_path / "big", step_unit="updates", step_size=4)
    assert big.curve(rs[:1]) == [0.0, 0.0]


def test_a_run_that_ends_between_two_steps_stands_with_its_last_epoch(tmp_path):
    # records(): epoch e has cost 10 e updates; steps of 25. A run solved at its third epoch
    # (30 updates) stops before step 2 (50) ends: its trial must see the 0.9, not the 0.2
    # of step 1 forever (a solved member counted as unsolved, and a floor cut its trial).
    from octosweep.jobs import member_attr

    reporter = real_reporter(tmp_path, step_unit="updates", step_size=25)
    rs = records(0.1, 0.2, 0.9)
    assert reporter.curve(rs) == [0.2] and reporter.curve(rs, ended=True) == [0.2, 0.9]
    assert reporter.curve(rs[:2]) == [] and reporter.curve(rs[:2], ended=True) == [0.2]  # ended before step 1
    reporter.report_records(rs)
    reporter.finish(rs)
    entry = reporter.trial.study.trials[0].system_attrs[member_attr(0)]
    assert entry["values"] == [0.2, 0.9] and entry["done"]
    # On an epoch's step, or a run that ended on a step's boundary, nothing is added.
    assert real_reporter(tmp_path / "e").curve(rs, ended=True) == [0.1, 0.2, 0.9]
    assert reporter.curve(records(0.1, 0.2, 0.3, 0.4, 0.5), ended=True) == [0.2, 0.5]


def test_a_bad_pruner_step_unit_is_one_line():
    from octosweep.jobs import build_pruner

    with pytest.raises(ValueError, match=r"pruner.step_unit must be one of .*got 'seconds'"):
        build_pruner({"name": "median", "step_unit": "seconds"})
    with pytest.raises(ValueError, match=r"pruner.step_size must be > 0, got 0"):
        build_pruner({"name": "median", "step_unit": "cpu_s", "step_size": 0})


def test_a_floor_cuts_a_trial_that_shows_nothing_by_its_step_where_hyperband_promotes_ties():
    import optuna

    from octosweep.jobs import build_pruner

    spec = {"name": "hyperband", "min_resource": 1, "max_resource": 9, "reduction_factor": 3}
    for floor in (None, 0.0):
        pruner = build_pruner({**spec, "floor": floor, "floor_step": 3})
        study = optuna.create_study(direction="maximize", pruner=pruner)
        cut = []
        for curve in ([0.0] * 9, [0.0] * 9, [0.0, 0.0, 0.1, 0.5, 0.9, 0.9, 0.9, 0.9, 0.9]):
            trial = study.ask()
            for step, value in enumerate(curve, start=1):
                trial.report(value, step)
                if trial.should_prune():
                    cut.append(step)
                    study.tell(trial, state=optuna.trial.TrialState.PRUNED)
                    break
            else:
                cut.append(None)
                study.tell(trial, curve[-1])
        # Hyperband alone never cuts all-zero curves (each ties the best at every rung); the
        # floor cuts them at its step, and spares the curve that rose by then.
        assert cut == ([None, None, None] if floor is None else [3, 3, None]), (floor, cut)


@pytest.mark.parametrize(
    ("variant_step", "cut"),
    [(None, {"nothing on wall_far": None, "wall_far shows at step 4": None}),
     (3, {"nothing on wall_far": 3, "wall_far shows at step 4": 3}),
     (4, {"nothing on wall_far": 4, "wall_far shows at step 4": None})],
)  # fmt: skip
def test_a_floor_per_variant_cuts_a_trial_that_solves_one_task_and_shows_nothing_on_the_other(
    tmp_path, variant_step, cut
):
    import optuna

    from octosweep.jobs import MEMBERS_ATTR, build_pruner
    from octosweep.member_aggregate import TrialAggregate
    from octosweep.trial import TrialReporter

    # Members as the sweeper lays them out: 2 variants x 2 seeds, the seed last.
    variants = ["task=office", "task=office", "task=wall_far", "task=wall_far"]
    office = [[0.5, 1.0, 1.0, 1.0, 1.0], [0.0, 1.0, 1.0, 1.0, 1.0]]
    curves = {  # each member's test success at steps 1-5
        "nothing on wall_far": [*office, [0.0] * 5, [0.0] * 5],
        "wall_far shows at step 4": [*office, [0.0] * 5, [0.0, 0.0, 0.0, 1.0, 0.0]],
    }
    spec = {"name": "none", "floor": 0.0, "floor_step": 2, "variant_floor_step": variant_step}
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'study.db'}")
    study = optuna.create_study(storage=storage, pruner=build_pruner(spec), direction="maximize")
    members = {"members": [f"{v} seed={k % 2}" for k, v in enumerate(variants)], "variants": variants}
    study.set_user_attr(MEMBERS_ATTR, {**members, "aggregate": "mean"})
    seen = {}
    for name, member_curves in curves.items():
        trial = study.ask()
        how = TrialAggregate("mean")
        reporters = [TrialReporter(trial, storage, m, len(member_curves), how) for m in range(len(member_curves))]
        seen[name] = None
        try:
            for step in range(1, 6):
                for reporter, curve in zip(reporters, member_curves, strict=True):
                    reporter.report(step, curve[step - 1])
        except optuna.TrialPruned:
            seen[name] = step
    # The mean (at least 0.5 from step 2) never meets the floor; per variant, wall_far's
    # members that have shown no success by the variant's step are cut there, and one success
    # shown by then spares them.
    assert seen == cut


@pytest.mark.parametrize(
    ("across", "shown"),
    [(None, {"office only": 0.5, "both half": 0.5}), ("min", {"office only": 0.0, "both half": 0.5})],
)
def test_a_trial_as_good_as_its_worst_variant(tmp_path, across, shown):
    """What the pruner ranks trials by at a step: a trial that has solved Office on both seeds
    and WallFar on neither ties, on the members' mean, with one that has solved each task on
    one seed; as its worst variant it ranks below it, as a target of every task solved asks."""
    import optuna

    from octosweep.member_aggregate import TrialAggregate
    from octosweep.trial import TrialReporter

    variants = ("task=office", "task=office", "task=wall_far", "task=wall_far")
    how = TrialAggregate("mean", across, variants)
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'study.db'}")
    study = optuna.create_study(storage=storage, direction="maximize")
    seen = {}
    for name, values in {"office only": (1.0, 1.0, 0.0, 0.0), "both half": (1.0, 0.0, 1.0, 0.0)}.items():
        trial = study.ask()
        for member, value in enumerate(values):
            TrialReporter(trial, storage, member, len(values), how).report(1, value)
        seen[name] = study.trials[-1].intermediate_values[1]
    assert seen == shown


def test_the_floor_asks_what_the_members_have_shown_not_the_worst_variants_value(tmp_path):
    """As its worse task, a trial that has solved WallFar and not yet Office is at 0: the
    floor must not read that as a trial that shows nothing."""
    import optuna

    from octosweep.jobs import MEMBERS_ATTR, build_pruner
    from octosweep.member_aggregate import TrialAggregate
    from octosweep.trial import TrialReporter

    variants = ("task=office", "task=office", "task=wall_far", "task=wall_far")
    spec = {"name": "none", "floor": 0.0, "floor_step": 2, "variant_floor_step": 4}
    storage = optuna.storages.RDBStorage(f"sqlite:///{tmp_path / 'study.db'}")
    study = optuna.create_study(storage=storage, pruner=build_pruner(spec), direction="maximize")
    study.set_user_attr(
        MEMBERS_ATTR, {"members": [f"{v} seed={k % 2}" for k, v in enumerate(variants)], "variants": list(variants)}
    )
    how = TrialAggregate("mean", "min", variants)
    curves = {  # each member's test success at steps 1-5
        "wall_far first, office at step 4": [[0, 0, 0, 1, 1], [0] * 5, [0, 1, 1, 1, 1], [0, 1, 1, 1, 1]],
        "nothing": [[0] * 5] * 4,
    }
    cut = {}
    for name, member_curves in curves.items():
        trial = study.ask()
        reporters = [TrialReporter(trial, storage, m, len(variants), how) for m in range(len(variants))]
        cut[name] = None
        try:
            for step in range(1, 6):
                for reporter, curve in zip(reporters, member_curves, strict=True):
                    reporter.report(step, float(curve[step - 1]))
        except optuna.TrialPruned:
            cut[name] = step
    assert cut == {"wall_far first, office at step 4": None, "nothing": 2}
    assert study.trials[0].intermediate_values[3] == 0.0  # its worse task's value, all the same


def test_a_bad_variant_aggregate_is_refused():
    from octosweep.member_aggregate import TrialAggregate

    with pytest.raises(ValueError, match=r"hydra.sweeper.variant_aggregate must be one of .*got 'worst'"):
        TrialAggregate("mean", "worst", ("task=office",))


def test_a_floor_per_variant_needs_a_floor():
    from octosweep.jobs import build_pruner

    with pytest.raises(ValueError, match="variant_floor_step needs a floor"):
        build_pruner({"name": "hyperband", "variant_floor_step": 12})


@pytest.mark.parametrize(
    ("overrides", "success", "reason"),
    [
        (["epochs=3"], (0.0, 0.0), None),
        (["epochs=3"], (0.0, 0.0, 0.0), StopReason.epochs),
        (["epochs=3", "stop.threshold=0.5"], (0.0, 0.6), StopReason.solved),
        # Solved at the last epoch is solved, not out of epochs.
        (["epochs=2", "stop.threshold=0.5"], (0.0, 0.6), StopReason.solved),
        (["epochs=9", "stop.max_cost=20", "objective.unit=updates"], (0.0, 0.0), StopReason.max_cost),
    ],
)
def test_the_stopper_gives_one_reason(overrides, success, reason):
    stopper = Stopper(compose_stop_cfg(*overrides), LocalComm(), None)
    assert stopper.after_epoch(records(*success)) == reason
    assert stopper.at_start(records(*success)) == reason


def test_the_stopper_prunes_only_where_the_run_goes_on(tmp_path):
    cfg = compose_stop_cfg("epochs=3")
    assert Stopper(cfg, LocalComm(), real_reporter(tmp_path / "a", 1)).after_epoch(records(0.0)) == StopReason.pruned
    assert (
        Stopper(cfg, LocalComm(), real_reporter(tmp_path / "b", 1)).after_epoch(records(0, 0, 0)) == StopReason.epochs
    )
    assert Stopper(cfg, LocalComm(), real_reporter(tmp_path / "c", 1)).at_start(records(0.0)) is None


def test_monitors_show_each_epoch_and_the_reason(caplog, capsys):
    caplog.set_level(logging.INFO, logger="octosweep.monitors")
    log = EpochLog(compose_stop_cfg("stop.threshold=0.5"))
    bar = ProgressBar(total=3, initial=1, desc="RandomDirection")
    for record in records(0.2, 0.6)[1:]:
        log.epoch_done(record)
        bar.epoch_done(record)
    log.close(StopReason.solved)
    bar.close(StopReason.solved)
    assert "epoch 2: test success 0.600" in caplog.text and "solved at epoch 2" in caplog.text
    assert "2/3" in capsys.readouterr().err


def test_a_job_takes_its_pruner_steps_from_the_study_the_sweeper_made(tmp_path):
    import optuna

    from octosweep.jobs import PRUNER_ATTR
    from octosweep.trial import open_trial

    url = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(study_name="s", storage=url)
    study.set_user_attr(PRUNER_ATTR, {"name": "median", "step_unit": "updates", "step_size": 25.0})
    reporter = open_trial({"storage": url, "study_name": "s", "number": study.ask().number})
    assert reporter is not None and (reporter.step_unit, reporter.step_size) == ("updates", 25.0)
    assert reporter.curve(records(0.1, 0.2, 0.3)) == [0.2]
