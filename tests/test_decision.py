"""benchmarks.decision: a trained policy flown on another map, its decisions and the A*
planner's queries timed on the same episodes, and bad input as one line."""

from __future__ import annotations

import json

import numpy as np
from conftest import TINY, run_job

from benchmarks.decision import main


def test_a_policy_from_a_room_is_timed_against_the_planner_on_office(tmp_path, capsys):
    run, out = tmp_path / "run", tmp_path / "decision.json"
    run_job(run, *TINY, "task=wall_near", "observation_type=raycast", "epochs=1", "evaluate=false")
    assert main(["--run-dir", str(run), "--episodes", "2", "--out", str(out), "task=office"]) == 0
    said = capsys.readouterr().out
    report = json.loads(out.read_text())
    assert said.startswith("task=office: a decision") and str(out) in said

    lengths = report["episode_decisions"]
    assert len(lengths) == 2 and all(1 <= n <= 1000 for n in lengths)  # Office's T
    assert report["decisions"] == sum(lengths)  # one timed decision per step flown
    assert report["planner"]["solvable"] == 2  # Office's start and goal are joined
    assert report["planner"]["grid_shape"] == [122, 48, 10]  # geb079 at depth 14, 0.32 m voxels
    decision, query = report["decision_ms"]["median"], report["planner"]["query_ms"]["median"]
    assert 0 < decision and 0 < query
    assert np.isclose(report["query_over_decision"], query / decision)
    assert np.isclose(report["episode_decisions_over_query"], np.median(lengths) * decision / query)


def test_a_target_whose_observations_do_not_fit_is_one_line(tmp_path, capsys):
    run = tmp_path / "run"
    run_job(run, *TINY, "task=wall_near", "epochs=1", "evaluate=false")  # the thesis's 26 values
    assert main(["--run-dir", str(run), "--out", str(tmp_path / "d.json"), "task=office"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m benchmarks.decision: error: task Office gives observation of shape")
    assert len(err.splitlines()) == 1
    assert main(["--run-dir", str(run), "task=nowhere"]) == 2
    assert "bad target 'task=nowhere'" in capsys.readouterr().err
