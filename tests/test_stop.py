"""Stop when solved, the solved record, and the time-to-solve objective."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest
from conftest import TINY, run_job

from octosweep.objective import Solved, objective, solved_at, time_to_solve
from octosweep.run_files import EpochRecord


def records(*success: float) -> list[EpochRecord]:
    """Epoch e: 10 e updates, 100 e env steps, 1.5 e wall seconds, 1.2 e CPU seconds."""
    return [
        EpochRecord(
            epoch=e,
            env_steps=100 * e,
            updates=10 * e,
            train_success=0.0,
            test_success=s,
            test_mean_return=0.0,
            actor_loss=0.0,
            critic_loss=0.0,
            mean_q=0.0,
            wall_s=1.5 * e,
            cpu_s=1.2 * e,
        )
        for e, s in enumerate(success, start=1)
    ]


def test_solved_at_needs_patience_epochs_in_a_row():
    rs = records(0.2, 0.9, 0.5, 0.95, 1.0, 0.3)
    assert solved_at(rs, 0.9) == Solved(epoch=2, updates=20, env_steps=200, wall_s=3.0, cpu_s=2.4)
    assert solved_at(rs, 0.9, patience=2) == Solved(epoch=5, updates=50, env_steps=500, wall_s=7.5, cpu_s=6.0)
    assert solved_at(rs, 0.9, patience=3) is None
    assert solved_at(rs, 1.0) == Solved(5, 50, 500, 7.5, 6.0)


def test_time_to_solve_ranks_unsolved_runs_below_solved_ones_by_how_close_they_came():
    solved = records(0.0, 1.0, 1.0)
    assert time_to_solve(solved, 0.9, 1, "wall_s", 2.0) == -3.0
    assert time_to_solve(solved, 0.9, 1, "updates", 2.0) == -20.0
    assert time_to_solve(solved, 0.9, 1, "env_steps", 2.0) == -200.0
    assert time_to_solve(solved, 0.9, 1, "cpu_s", 2.0) == pytest.approx(-2.4)
    # Never solved: 4.5 s of budget x (2 - 0.6) and x (2 - 0.1).
    close, far = records(0.1, 0.3, 0.6), records(0.0, 0.0, 0.1)
    assert time_to_solve(close, 0.9, 1, "wall_s", 2.0) == pytest.approx(-4.5 * 1.4)
    assert time_to_solve(far, 0.9, 1, "wall_s", 2.0) == pytest.approx(-4.5 * 1.9)
    # Solved at the last epoch of the same budget still beats the closest unsolved run.
    assert time_to_solve(records(0.0, 0.0, 0.9), 0.9, 1, "wall_s", 2.0) > time_to_solve(close, 0.9, 1, "wall_s", 2.0)
    # With a budget (stop.max_cost) an unsolved run scores that budget, not what it ran: a
    # cheap run that learnt nothing ranks below a costly one that came close.
    assert time_to_solve(far, 0.9, 1, "wall_s", 2.0, budget=10.0) == pytest.approx(-10.0 * 1.9)
    assert time_to_solve(records(0.1, 0.6), 0.9, 1, "wall_s", 2.0, budget=10.0) > time_to_solve(
        records(0.0), 0.9, 1, "wall_s", 2.0, budget=10.0
    )
    assert time_to_solve(solved, 0.9, 1, "wall_s", 2.0, budget=10.0) == -3.0  # solved: its own cost
    assert objective(solved, "time_to_solve", threshold=0.9, unit="updates") == -20.0
    assert math.isnan(objective([], "time_to_solve"))
    with pytest.raises(ValueError, match="objective.unit"):
        time_to_solve(solved, 0.9, 1, "hours", 2.0)


def result(run_dir: Path) -> dict:
    return json.loads((run_dir / "result.json").read_text())


def test_a_solved_run_stops_evaluates_and_records_when(tmp_path):
    run_dir = tmp_path / "run"
    # Threshold 0: every epoch counts as solved, so patience decides where it stops.
    value = run_job(
        run_dir,
        *TINY,
        "epochs=4",
        "stop.threshold=0.0",
        "stop.patience=2",
        "objective.name=time_to_solve",
        "objective.unit=updates",
    )
    got = result(run_dir)
    progress = pd.read_csv(run_dir / "progress.csv")
    assert got["status"] == "complete" and got["epochs"] == 2 and len(progress) == 2
    assert got["stopped_when_solved"] is True
    assert got["solved"] == {
        "threshold": 0.0,
        "patience": 2,
        "epoch": 2,
        "updates": int(progress.updates[1]),
        "env_steps": int(progress.env_steps[1]),
        "wall_s": float(progress.wall_s[1]),
        "cpu_s": float(progress.cpu_s[1]),
    }
    assert 0 < progress.cpu_s[0] < progress.cpu_s[1]
    assert value == got["objective"]["value"] == -progress.updates[1]
    assert (run_dir / "episodes.parquet").exists()  # evaluated as usual


def test_without_stop_every_epoch_runs_and_solved_is_recorded(tmp_path):
    run_dir = tmp_path / "run"
    run_job(run_dir, *TINY, "epochs=3", "objective.threshold=0.5")
    got, progress = result(run_dir), pd.read_csv(run_dir / "progress.csv")
    assert got["epochs"] == 3 and got["stopped_when_solved"] is False
    reached = progress[progress.test_success >= 0.5]
    expected = None if reached.empty else int(reached.epoch.iloc[0])
    assert got["solved"]["epoch"] == expected and got["solved"]["threshold"] == 0.5


def test_a_run_killed_after_its_solving_epoch_resumes_to_its_end(tmp_path):
    run_dir = tmp_path / "run"
    args = (*TINY, "epochs=4", "stop.threshold=0.0")
    run_job(run_dir, *args)
    first = result(run_dir)
    (run_dir / "result.json").unlink()  # as if killed after the checkpoint, before the result
    run_job(run_dir, *args)
    again = result(run_dir)
    assert len(pd.read_csv(run_dir / "progress.csv")) == 1  # no epoch trained again
    assert again["solved"] == first["solved"] and again["epochs"] == 1


def test_a_run_ends_unsolved_at_its_cost_limit_and_scores_the_whole_budget(tmp_path):
    run_dir = tmp_path / "run"
    per_epoch = 2 * 2  # n_cycles x n_batches updates
    value = run_job(
        run_dir,
        *TINY,
        "epochs=10",
        "stop.threshold=1.0",
        "stop.patience=20",  # never met within 10 epochs: the cost limit ends it
        f"stop.max_cost={2.5 * per_epoch}",
        "objective.name=time_to_solve",
        "objective.unit=updates",
    )
    got, progress = result(run_dir), pd.read_csv(run_dir / "progress.csv")
    # The limit is checked after each epoch: epoch 3 is the first at or past 10 updates.
    assert got["epochs"] == 3 and len(progress) == 3 and got["stop_reason"] == "max_cost"
    assert got["status"] == "complete" and got["solved"]["epoch"] is None
    final = progress.test_success.iloc[-1]
    assert value == got["objective"]["value"] == pytest.approx(-2.5 * per_epoch * (2.0 - final))


def test_beat_best_ends_a_run_that_can_no_longer_beat_the_best_trial(tmp_path):
    import optuna

    from octosweep.distributed import LocalComm
    from octosweep.stopping import Stopper
    from octosweep.trial import open_trial

    url = f"sqlite:///{tmp_path / 'study.db'}"
    study = optuna.create_study(study_name="s", storage=url, direction="maximize")
    job = {"storage": url, "study_name": "s", "number": study.ask().number}
    cfg = compose_stop_cfg("stop.beat_best=1.5", "objective.name=time_to_solve", "objective.unit=updates")
    reporter = open_trial(job)
    assert reporter is not None and reporter.best_value() is None

    def stop_reason(cfg, records, reporter, comm):
        reason = Stopper(cfg, comm, reporter).at_start(records)
        return None if reason is None else reason.value

    assert stop_reason(cfg, records(0.0, 0.0), reporter, LocalComm()) is None  # no best trial yet
    study.add_trial(optuna.trial.create_trial(value=-12.0))  # solved in 12 updates (median of its seeds)
    assert reporter.best_value() == -12.0
    assert stop_reason(cfg, records(0.0), reporter, LocalComm()) is None  # 10 updates < 1.5 x 12
    assert stop_reason(cfg, records(0.0, 0.0), reporter, LocalComm()) == "beat_best"  # 20 >= 18
    # Solved runs stop as solved; outside a sweep the rule has nothing to compare with.
    solved_cfg = compose_stop_cfg("stop.beat_best=1.5", "stop.threshold=0.5", "objective.name=time_to_solve")
    assert stop_reason(solved_cfg, records(0.0, 0.9), reporter, LocalComm()) == "solved"
    assert stop_reason(cfg, records(0.0, 0.0), None, LocalComm()) is None


def test_beat_best_needs_the_time_to_solve_objective():
    from octosweep.config import validate

    with pytest.raises(ValueError, match="stop.beat_best needs objective.name=time_to_solve"):
        validate(compose_stop_cfg("stop.beat_best=2"))
    with pytest.raises(ValueError, match="stop.max_cost must be > 0 or null, got -1"):
        validate(compose_stop_cfg("stop.max_cost=-1"))


def compose_stop_cfg(*overrides: str):
    from hydra import compose, initialize_config_dir

    from octosweep.config import CONF_DIR, register_schema

    register_schema()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def test_projected_time_to_solve_ranks_hand_made_curves_as_a_person_would():
    from octosweep.objective import projected_time_to_solve

    # Ten epochs of 10 updates each, a budget of 100 updates; solved at 0.9.
    curves = {
        "solved at epoch 3": (0.2, 0.5, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9),
        "solved at epoch 9": (0.0, 0.0, 0.1, 0.2, 0.3, 0.5, 0.6, 0.8, 0.9, 0.9),
        "at 0.8 and rising fast": (0.0, 0.0, 0.0, 0.0, 0.0, 0.2, 0.4, 0.5, 0.7, 0.8),
        "at 0.8 and rising slowly": (0.0, 0.3, 0.5, 0.6, 0.7, 0.72, 0.74, 0.76, 0.78, 0.8),
        "stuck at 0.8": (0.8,) * 10,
        "fell back to 0.5": (0.5, 0.6, 0.7, 0.8, 0.8, 0.7, 0.6, 0.5, 0.5, 0.5),
        "stuck at 0.3": (0.3,) * 10,
        "never moved": (0.0,) * 10,
    }

    def score(success):
        return projected_time_to_solve(records(*success), 0.9, 1, "updates", 2.0, budget=100)

    scores = {name: score(curve) for name, curve in curves.items()}
    assert list(sorted(scores, key=scores.get, reverse=True)) == list(curves)
    assert scores["solved at epoch 3"] == -30 and scores["never moved"] == -200
    assert all(scores[name] <= -100 for name in list(curves)[2:])  # every unsolved run below every solved one
    # time_to_solve ranks the two runs at 0.8 like the one stuck there: all three the same.
    flat = {name: time_to_solve(records(*curves[name]), 0.9, 1, "updates", 2.0, budget=100) for name in curves}
    assert flat["at 0.8 and rising fast"] == flat["stuck at 0.8"] == flat["at 0.8 and rising slowly"]
