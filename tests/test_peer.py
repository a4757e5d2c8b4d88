"""benchmarks/peer.py: the SB3 peer's record, the time-to-solve summary, reading result.json."""

from __future__ import annotations

import json

import pytest

from analysis.stats import solved_quantile as quantile
from benchmarks.peer import (
    append_finished,
    load_finished,
    make_env,
    ours_overrides,
    page,
    peer_run,
    read_result,
    summarize,
    table,
)

RESULT = {
    "status": "complete",
    "epochs": 4,
    "final_test_success": 0.95,
    "wall_s": 12.5,
    "env_steps": 3200,
    "updates": 160,
    "seed": 0,
}

# The peer at a size that trains in a second.
TINY_PEER = {"batch_size": 16, "buffer_size": 1000, "policy_kwargs": {"net_arch": [16]}}


def tiny_peer_run(threshold: float) -> dict:
    return peer_run(
        "random_direction",
        seed=0,
        threshold=threshold,
        budget=60,
        eval_every=20,
        eval_episodes=2,
        learning_starts=20,
        **TINY_PEER,
    )


def check_record(record: dict, threshold: float) -> None:
    assert record["side"] == "peer" and record["task"] == "random_direction" and record["seed"] == 0
    assert set(record["solved"]) == {"threshold", "wall_s", "updates", "env_steps", "eval_s"}
    assert record["solved"]["threshold"] == threshold
    assert [p["env_steps"] for p in record["curve"]] == [20 * (i + 1) for i in range(len(record["curve"]))]
    assert all(0 <= p["test_success"] <= 1 for p in record["curve"])
    # one update per env step after learning_starts (SB3 trains after the step's callback)
    assert all(p["updates"] == max(0, p["env_steps"] - 20 - 1) for p in record["curve"])
    assert record["final_test_success"] == record["curve"][-1]["test_success"]
    json.dumps(record)


def test_a_solved_peer_run_stops_at_the_evaluation_that_solved_it():
    # Threshold 0: the first evaluation (at 20 env steps) solves it, whatever the policy does.
    record = tiny_peer_run(0.0)
    check_record(record, 0.0)
    first = record["curve"][0]
    assert len(record["curve"]) == 1 and record["env_steps"] == first["env_steps"] == 20
    solved = record["solved"]
    assert (solved["env_steps"], solved["updates"]) == (first["env_steps"], first["updates"]) == (20, 0)
    assert solved["updates"] == record["updates"]
    assert solved["wall_s"] == first["wall_s"] > 0 and solved["eval_s"] == first["eval_s"] > 0


def test_an_unsolved_peer_run_uses_its_whole_budget():
    # Test success cannot reach 1.01: every evaluation of the budget runs, and none solves.
    record = tiny_peer_run(1.01)
    check_record(record, 1.01)
    assert [p["env_steps"] for p in record["curve"]] == [20, 40, 60]
    assert record["env_steps"] == 60 and record["curve"][-1]["updates"] == 60 - 20 - 1
    assert record["updates"] == 60 - 20  # the last step trains after its evaluation
    assert all(v is None for k, v in record["solved"].items() if k != "threshold")


def runs(*solved):
    return [{"solved": {"wall_s": w, "updates": u, "env_steps": e}} for w, u, e in solved]


def test_summary_counts_unsolved_runs_as_slowest():
    # 3 solved: median is the middle, q1/q3 halfway between neighbours
    s = summarize(runs((10.0, 100, 1000), (30.0, 300, 3000), (20.0, 200, 2000)))
    assert s["runs"] == 3 and s["solved"] == 3
    assert s["wall_s"] == {"median": 20.0, "q1": 15.0, "q3": 25.0}
    assert s["updates"] == {"median": 200, "q1": 150, "q3": 250}
    # one unsolved: sorted [10, 30, inf]; median 30, q1 20, q3 between 30 and inf -> null
    s = summarize(runs((30.0, 300, 3000), (None, None, None), (10.0, 100, 1000)))
    assert s["solved"] == 2
    assert s["env_steps"] == {"median": 3000, "q1": 2000, "q3": None}
    # two unsolved of three: [10, inf, inf]; even q1 (halfway between 10 and inf) is null
    s = summarize(runs((None, None, None), (10.0, 100, 1000), (None, None, None)))
    assert s["solved"] == 1 and s["wall_s"] == {"median": None, "q1": None, "q3": None}
    # four runs, one unsolved: [1, 2, 4, inf] -> q1 at 0.75: 1.75, median 3, q3 at 2.25: null
    assert quantile([4, None, 1, 2], 0.25) == pytest.approx(1.75)
    assert quantile([4, None, 1, 2], 0.5) == pytest.approx(3.0)
    assert quantile([4, None, 1, 2], 0.75) is None
    assert quantile([], 0.5) is None
    s = summarize([])
    assert s["solved"] == 0 and s["wall_s"]["median"] is None
    assert "-" in table({"t": {"peer": s, "ours": summarize(runs((5.0, 50, 500)))}})


def test_read_result_with_a_solved_epoch():
    solved = {"threshold": 0.9, "patience": 1, "epoch": 3, "updates": 120, "env_steps": 2400, "wall_s": 9.25}
    record = read_result({**RESULT, "solved": solved})
    assert record["solved"] == solved
    assert (record["epochs"], record["wall_s"], record["env_steps"], record["updates"]) == (4, 12.5, 3200, 160)


def test_read_result_never_solved_and_before_the_key_existed():
    unsolved = {"threshold": 0.9, "patience": 1, "epoch": None, "updates": None, "env_steps": None, "wall_s": None}
    record = read_result({**RESULT, "solved": unsolved})
    assert record["solved"]["epoch"] is None and record["solved"]["wall_s"] is None
    assert summarize([record])["solved"] == 0
    with pytest.raises(KeyError, match="solved"):
        read_result(RESULT)


def test_ours_overrides_keep_the_users_keys():
    assert ours_overrides("wall_near", 2, 0.9, 30, ["agent=her_td3"]) == [
        "task=wall_near",
        "goal_frame=absolute",
        "seed=2",
        "agent=her_td3",
        "stop.threshold=0.9",
        "epochs=30",
        "evaluate=false",
        "progress_bar=false",
    ]
    assert "evaluate=false" not in ours_overrides("wall_near", 0, 0.9, 30, ["agent=her_sac", "evaluate=true"])


def test_finished_runs_are_read_back_and_runs_of_other_settings_refused(tmp_path):
    log = tmp_path / "peer.runs.jsonl"
    settings = {"threshold": 0.9, "peer": {"budget": 100}, "ours": {"epochs": 2, "overrides": ["agent=her_fast"]}}
    assert load_finished(log, settings) == []
    done = {"side": "peer", "task": "wall_near", "seed": 0, "solved": {"wall_s": 1.0}}
    failed = {"side": "ours", "task": "wall_near", "seed": 0, "error": "the app failed (1)"}
    append_finished(log, settings, done)
    append_finished(log, settings, failed)
    with log.open("a") as f:
        f.write('{"side": "ours", "ta')  # a kill in the middle of a line
    assert load_finished(log, settings) == [done]  # the failed run is run again
    with pytest.raises(SystemExit, match="other settings"):
        load_finished(log, {**settings, "threshold": 0.8})


def test_page_sets_both_sides_and_their_ratio_side_by_side():
    solved = {"threshold": 0.9, "epoch": 1, "wall_s": 10.0, "updates": 100, "env_steps": 1000}
    records = [
        {"side": "ours", "task": "wall_near", "seed": 0, "solved": solved},
        {"side": "peer", "task": "wall_near", "seed": 0, "solved": {**solved, "wall_s": 30.0}},
    ]
    report = {
        "threshold": 0.9,
        "seeds": [0],
        "sb3_version": "2",
        "peer": {
            "learning_starts": 1000,
            "batch_size": 256,
            "policy_kwargs": {"net_arch": [256, 256]},
            "replay_buffer_kwargs": {"n_sampled_goal": 4},
            "eval_every": 1000,
            "eval_episodes": 10,
            "budget": 30000,
        },
        "ours": {"epochs": 75, "overrides": ["agent=her_fast"]},
        "parallel": 1,
        "ran_now": 2,
        "cpu_count": 2,
        "platform": "Linux",
        "load_average_before": [1.0],
        "load_average_after": [1.0],
        "summary": {
            "wall_near": {side: summarize([r for r in records if r["side"] == side]) for side in ("peer", "ours")}
        },
        "runs": records,
    }
    text = page(report, "python -m benchmarks.peer --tasks wall_near")
    row = next(line for line in text.splitlines() if line.startswith("| wall_near"))
    assert row.split(" | ")[1:6] == ["1 / 1", "1 / 1", "30.0 [30.0, 30.0]", "10.0 [10.0, 10.0]", "3.0x"]
    assert "`python -m benchmarks.peer --tasks wall_near`" in text


def test_the_peer_runs_where_the_observation_is_empty():
    # WallBlind (absolute frame) observes only its goals: SB3's predict cannot take a zero-size key.
    env = make_env("wall_blind")
    obs, _ = env.reset(seed=0)
    assert obs["observation"].tolist() == [0.0] and env.observation_space["observation"].shape == (1,)
    record = peer_run(
        "wall_blind", seed=0, budget=260, eval_every=130, eval_episodes=1, learning_starts=210, **TINY_PEER
    )
    assert [p["env_steps"] for p in record["curve"]] == [130, 260]
    assert record["curve"][-1]["updates"] == 260 - 210 - 1  # it trained
