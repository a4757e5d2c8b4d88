"""benchmarks/peer.py: the peers' records (TD3 and TQC), the time-to-solve summary, reading result.json,
the runs log and the page."""

from __future__ import annotations

import copy
import json

import pytest

from analysis.stats import solved_quantile as quantile
from benchmarks.peer import (
    PEERS,
    append_finished,
    env_changes,
    load_finished,
    make_env,
    ours_overrides,
    page,
    peer_run,
    peers_as_run,
    read_result,
    run_line,
    side_settings,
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

# A peer at a size that trains in a second.
TINY_PEER = {"batch_size": 16, "buffer_size": 1000, "policy_kwargs": {"net_arch": [16]}}
# One of each algo: TD3 with its action noise, TQC with its entropy.
TINY_PEERS = ["td3", "tqc_reach"]


def tiny_peer_run(peer: str, threshold: float) -> dict:
    return peer_run(
        peer,
        "random_direction",
        seed=0,
        threshold=threshold,
        budget=60,
        eval_every=20,
        eval_episodes=2,
        learning_starts=20,
        **TINY_PEER,
    )


def check_record(record: dict, peer: str, threshold: float) -> None:
    assert record["side"] == peer and record["task"] == "random_direction" and record["seed"] == 0
    assert record["settings"]["algo"] == PEERS[peer]["algo"]
    assert record["settings"]["action_noise_std"] == PEERS[peer]["action_noise_std"]
    assert set(record["solved"]) == {"threshold", "wall_s", "cpu_s", "updates", "env_steps", "eval_s"}
    assert 0 < record["cpu_s"]  # this process's CPU, a torch thread's, while it trained
    assert record["solved"]["threshold"] == threshold
    assert [p["env_steps"] for p in record["curve"]] == [20 * (i + 1) for i in range(len(record["curve"]))]
    assert all(0 <= p["test_success"] <= 1 for p in record["curve"])
    # one update per env step after learning_starts (SB3 trains after the step's callback)
    assert all(p["updates"] == max(0, p["env_steps"] - 20 - 1) for p in record["curve"])
    assert record["final_test_success"] == record["curve"][-1]["test_success"]
    json.dumps(record)


@pytest.mark.parametrize("peer", TINY_PEERS)
def test_a_solved_peer_run_stops_at_the_evaluation_that_solved_it(peer):
    # Threshold 0: the first evaluation (at 20 env steps) solves it, whatever the policy does.
    record = tiny_peer_run(peer, 0.0)
    check_record(record, peer, 0.0)
    first = record["curve"][0]
    assert len(record["curve"]) == 1 and record["env_steps"] == first["env_steps"] == 20
    solved = record["solved"]
    assert (solved["env_steps"], solved["updates"]) == (first["env_steps"], first["updates"]) == (20, 0)
    assert solved["updates"] == record["updates"]
    assert solved["wall_s"] == first["wall_s"] > 0 and solved["eval_s"] == first["eval_s"] > 0
    assert solved["cpu_s"] == first["cpu_s"] > 0


@pytest.mark.parametrize("peer", TINY_PEERS)
def test_an_unsolved_peer_run_uses_its_whole_budget(peer):
    # Test success cannot reach 1.01: every evaluation of the budget runs, and none solves.
    record = tiny_peer_run(peer, 1.01)
    check_record(record, peer, 1.01)
    assert [p["env_steps"] for p in record["curve"]] == [20, 40, 60]
    assert record["env_steps"] == 60 and record["curve"][-1]["updates"] == 60 - 20 - 1
    assert record["updates"] == 60 - 20  # the last step trains after its evaluation
    assert all(v is None for k, v in record["solved"].items() if k != "threshold")


def test_a_peer_run_stops_at_its_cpu_cap():
    # A cap of 0.05 CPU s ends the run long before its 60 env steps' budget: unsolved, and said so.
    record = peer_run("td3", "random_direction", seed=0, threshold=1.01, budget=10_000, eval_every=20,
                      eval_episodes=2, learning_starts=20, max_cpu_s=0.05, **TINY_PEER)  # fmt: skip
    assert record["stopped_at_cpu_cap"] and record["max_cpu_s"] == 0.05
    assert 0 < record["env_steps"] < 10_000 and record["cpu_s"] >= 0.05
    assert record["solved"]["env_steps"] is None
    assert "stopped at the 0.05 CPU s cap" in run_line(record)
    uncapped = tiny_peer_run("td3", 1.01)
    assert not uncapped["stopped_at_cpu_cap"] and uncapped["max_cpu_s"] is None


def runs(*solved):
    """Records solved at (wall s, updates, env steps); their CPU seconds are half their wall's."""
    return [
        {"solved": {"wall_s": w, "cpu_s": None if w is None else w / 2, "updates": u, "env_steps": e}}
        for w, u, e in solved
    ]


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
    text = table({"t": {"ours": summarize(runs((5.0, 50, 500))), "td3": s, "tqc_push": s}})
    assert text.splitlines()[0].split() == ["task", "metric", "ours", "td3", "tqc_push"]
    assert "5.0 [5.0, 5.0]" in text and "- [-, -]" in text


def test_read_result_with_a_solved_epoch():
    solved = {
        "threshold": 0.9,
        "patience": 1,
        "epoch": 3,
        "updates": 120,
        "env_steps": 2400,
        "wall_s": 9.25,
        "cpu_s": 7.5,
    }
    record = read_result({**RESULT, "solved": solved})
    assert record["solved"] == solved
    assert (record["epochs"], record["wall_s"], record["env_steps"], record["updates"]) == (4, 12.5, 3200, 160)


def test_read_result_never_solved_and_before_the_key_existed():
    unsolved = {
        "threshold": 0.9,
        "patience": 1,
        "epoch": None,
        "updates": None,
        "env_steps": None,
        "wall_s": None,
        "cpu_s": None,
    }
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


def test_the_peers_are_rl_zoos_goal_env_settings():
    td3, reach, push = PEERS["td3"], PEERS["tqc_reach"], PEERS["tqc_push"]
    assert td3["algo"] == "td3" and td3["action_noise_std"] == 0.2
    assert td3["hyperparams"]["policy_kwargs"] == {"net_arch": [256, 256, 256]}
    assert reach["algo"] == push["algo"] == "tqc" and reach["action_noise_std"] is push["action_noise_std"] is None
    assert reach["hyperparams"]["policy_kwargs"] == {"net_arch": [64, 64], "n_critics": 1}
    assert (push["hyperparams"]["batch_size"], push["hyperparams"]["learning_starts"]) == (2048, 100)
    # --smoke's values replace a peer's own, and PEERS stays as it is
    small = peers_as_run({"tqc_push": {"batch_size": 8}})
    assert small["tqc_push"]["hyperparams"]["batch_size"] == 8 and push["hyperparams"]["batch_size"] == 2048
    assert small["td3"] == td3


def test_finished_runs_are_used_again_only_under_their_own_sides_settings(tmp_path):
    log = tmp_path / "peer.runs.jsonl"
    variants = {"fast": ["agent=her_fast"], "slide": ["agent=her_fast", "collision=slide"]}
    settings = side_settings(0.9, {"budget": 100}, peers_as_run({}), 2, variants)
    assert settings["slide"] == {"threshold": 0.9, "epochs": 2, "overrides": ["agent=her_fast", "collision=slide"]}
    assert settings["td3"]["peer"] == PEERS["td3"] and settings["td3"]["peer_budget"] == {"budget": 100}
    assert load_finished(log, settings) == ([], 0)
    done = [
        {"side": side, "task": "wall_near", "seed": 0, "solved": {"wall_s": 1.0}, "side_settings": settings[side]}
        for side in ("td3", "tqc_push", "fast", "slide")
    ]
    failed = {"side": "fast", "task": "wall_near", "seed": 1, "error": "the app failed (1)"}
    for record in (done[0], failed, *done[1:]):
        append_finished(log, record | ({"side_settings": settings["fast"]} if "error" in record else {}))
    with log.open("a") as f:
        f.write('{"side": "ours", "ta')  # a kill in the middle of a line
    assert load_finished(log, settings) == (done, 2)  # the failed run runs again
    # A peer changed: only its own runs go; a variant changed or dropped: only its own.
    changed = side_settings(0.9, {"budget": 100}, peers_as_run({"tqc_push": {"batch_size": 128}}), 2, variants)
    assert load_finished(log, changed)[0] == [done[0], done[2], done[3]]
    fewer = side_settings(0.9, {"budget": 100}, peers_as_run({}), 2, {"slide": variants["fast"]})
    assert load_finished(log, fewer)[0] == done[:2]
    # The threshold is every side's.
    assert load_finished(log, side_settings(0.8, {"budget": 100}, peers_as_run({}), 2, variants)) == ([], 6)


def page_cells(lines: list[str], heading: str) -> dict[str, dict[str, str]]:
    """The table under ``## heading`` as {task: {side: cell}}."""
    start = lines.index(f"## {heading}")
    header = next(line for line in lines[start:] if line.startswith("| task"))
    sides = header.strip("| ").split(" | ")[1:]
    rows = {}
    for line in lines[lines.index(header, start) + 2 :]:
        if not line.startswith("| "):
            break
        task, *cells = line.strip("| ").split(" | ")
        rows[task] = dict(zip(sides, cells, strict=True))
    return rows


def test_page_sets_every_variant_beside_every_peer_and_the_best_against_the_best():
    solved = {"threshold": 0.9, "epoch": 1, "wall_s": 10.0, "cpu_s": 8.0, "updates": 100, "env_steps": 1000}
    unsolved = dict.fromkeys(solved, None) | {"threshold": 0.9}
    records = [
        {"side": "fast", "task": "wall_near", "seed": 0, "solved": solved, "final_test_success": 1.0},
        {"side": "slide", "task": "wall_near", "seed": 0, "solved": {**solved, "updates": 50, "wall_s": 12.0}},
        {"side": "td3", "task": "wall_near", "seed": 0, "solved": {**solved, "wall_s": 30.0}},
        {"side": "tqc_reach", "task": "wall_near", "seed": 0, "solved": {**solved, "wall_s": 20.0, "updates": 7}},
        {"side": "tqc_push", "task": "wall_near", "seed": 0, "solved": unsolved}
        | {"env_steps": 30000, "wall_s": 900.0, "final_test_success": 0.2},
    ]
    sides = ("fast", "slide", "td3", "tqc_reach", "tqc_push")
    report = {
        "threshold": 0.9,
        "seeds": [0],
        "peers": {name: {**peer, "library": "sb3 2"} for name, peer in peers_as_run({}).items()},
        "peer_budget": {"budget": 30000, "eval_every": 1000, "eval_episodes": 10},
        "ours": {
            "epochs": 75,
            "variants": {"fast": ["agent=her_fast"], "slide": ["agent=her_fast", "collision=slide"]},
            "env_changes": {"slide": {"collision": ["stay", "slide"]}},
        },
        "parallel": 1,
        "ran_now": 5,
        "cpu_count": 2,
        "platform": "Linux",
        "load_average_before": [1.0],
        "load_average_after": [1.0],
        "summary": {"wall_near": {side: summarize([r for r in records if r["side"] == side]) for side in sides}},
        "runs": records,
    }
    lines = page(report, "python -m benchmarks.peer --tasks wall_near").splitlines()
    assert "`python -m benchmarks.peer --tasks wall_near`" in lines[4]
    ours = {name: next(line for line in lines if line.startswith(f"- Ours `{name}`:")) for name in sides[:2]}
    assert "agent=her_fast collision=slide" in ours["slide"]
    assert "not the peers' env: collision slide (the peers': stay)" in ours["slide"]
    assert "not the peers' env" not in ours["fast"]
    assert list(page_cells(lines, "Solved seeds")["wall_near"]) == list(sides)
    assert page_cells(lines, "Solved seeds")["wall_near"]["tqc_push"] == "0 / 1"
    assert page_cells(lines, "Wall seconds to solve")["wall_near"]["td3"] == "30.0 [30.0, 30.0]"
    assert page_cells(lines, "Updates to solve")["wall_near"]["tqc_reach"] == "7.0 [7.0, 7.0]"
    assert page_cells(lines, "CPU seconds to solve")["wall_near"]["fast"] == "8.0 [8.0, 8.0]"
    assert page_cells(lines, "Wall seconds to solve")["wall_near"]["tqc_push"] == "- [-, -]"
    final = page_cells(lines, "Final test success")["wall_near"]
    assert (final["fast"], final["tqc_push"], final["slide"]) == ("1.00", "0.20", "-")
    best = lines[lines.index("## The best of ours against the best peer") :]
    row = next(line for line in best if line.startswith("| wall_near")).strip("| ").split(" | ")
    # slide flies another env, so fast is the best of ours: updates, tqc_reach's 7 over fast's 100
    # (slide's 50 left out); CPU: a tie at 8; wall: tqc_reach's 20 over fast's 10
    assert row == ["wall_near", "0.1x (tqc_reach / fast)", "1.0x (td3 / fast)", "2.0x (tqc_reach / fast)"]
    assert any("Only variants on the peers' env count here, not `slide`." in line for line in best)
    settings = {name: next(line for line in lines if line.startswith(f"- Peer `{name}`")) for name in sides[2:]}
    assert "`TD3`" in settings["td3"] and "256 x 256 x 256" in settings["td3"] and "noise std 0.2" in settings["td3"]
    assert "FetchReach-v1" in settings["tqc_reach"] and "n_critics 1" in settings["tqc_reach"]
    assert "batch 2048" in settings["tqc_push"] and "after 100 steps" in settings["tqc_push"]
    assert all("no action noise" in settings[name] and "ent_coef auto" in settings[name] for name in sides[3:])


def test_a_variant_that_changes_the_collision_rule_flies_another_env_than_the_peers():
    variants = {"fast": ["agent=her_fast"], "slide": ["agent=her_fast", "collision=slide"]}
    assert env_changes(["wall_near", "office"], variants) == {"slide": {"collision": ["stay", "slide"]}}


def test_the_peer_runs_where_the_observation_is_empty():
    # WallBlind (absolute frame) observes only its goals: SB3's predict cannot take a zero-size key.
    env = make_env("wall_blind")
    obs, _ = env.reset(seed=0)
    assert obs["observation"].tolist() == [0.0] and env.observation_space["observation"].shape == (1,)
    record = peer_run(
        "td3", "wall_blind", seed=0, budget=260, eval_every=130, eval_episodes=1, learning_starts=210, **TINY_PEER
    )
    assert [p["env_steps"] for p in record["curve"]] == [130, 260]
    assert record["curve"][-1]["updates"] == 260 - 210 - 1  # it trained


def test_a_tqc_peer_waits_for_the_first_episode_to_end():
    # tqc_push's learning_starts (TQC's 100) is below WallNear's 200 steps, where HerReplayBuffer
    # has no ended episode to sample from yet: the first update comes after step 200.
    before = copy.deepcopy(PEERS)
    # its own networks (policy_kwargs), which SB3 would write use_sde into, at a tiny batch
    record = peer_run(
        "tqc_push", "wall_near", seed=0, budget=260, eval_every=130, eval_episodes=1, batch_size=16, buffer_size=1000
    )
    assert record["settings"]["learning_starts"] == 200 and record["settings"]["tau"] == 0.05
    assert [p["updates"] for p in record["curve"]] == [0, 260 - 200 - 1]
    assert PEERS == before  # SB3 writes into the policy_kwargs it is given, not into PEERS
