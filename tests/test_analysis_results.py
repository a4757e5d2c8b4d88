"""analysis.results: the committed summary (markdown tables and PNGs) of a study, on run
directories written here in the format of docs/CONTRACTS.md and real envs for the maps."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from test_analysis import episode_rows, write_run

from analysis.results import main, write_results

FRAMES = ("thesis", "absolute")
RD_CELLS = [("sparse", "continuous"), ("dense", "discrete")]


def final_success(cell: int, frame: str, seed: int) -> float:
    """A different final success per cell, frame and seed: (cell + 1) * (seed + 1) / 20, x2 for absolute."""
    return min(1.0, (cell + 1) * (seed + 1) / 20 * (2 if frame == "absolute" else 1))


# WallNear evaluation: from the start (-7.5, 0, 0) towards (7.5, 0, 0); the absolute-frame
# episode takes a full step and then collides twice, the thesis-frame one collides once.
START, GOAL = (-7.5, 0.0, 0.0), (7.5, 0.0, 0.0)
WALL_EPISODES = {
    "absolute": episode_rows(
        0, [(START, (3.5, 0, 0), False), ((-4, 0, 0), (3.5, 0, 0), True), ((-4, 0, 0), (3.5, 0, 0), True)], goal=GOAL
    ),
    "thesis": episode_rows(0, [(START, (0, 3.5, 0), True), (START, (0, 0, 1.0), False)], goal=GOAL),
}


@pytest.fixture
def study(tmp_path: Path) -> Path:
    root = tmp_path / "study"
    for frame in FRAMES:
        for seed in range(5):
            for c, (reward, obs) in enumerate(RD_CELLS):
                write_run(
                    root / "RandomDirection" / f"{reward}_{obs}_{frame}_{seed}",
                    [0.0, final_success(c, frame, seed)],
                    reward=reward,
                    observation=obs,
                    seed=seed,
                    goal_frame=frame,
                )
            write_run(
                root / "WallNear" / f"{frame}_{seed}",
                [0.0, 0.0 if frame == "thesis" else 1.0],
                task="WallNear",
                task_id="octree/WallNear-v0",
                seed=seed,
                goal_frame=frame,
                max_step_size=3.5,
                episodes=pd.DataFrame(WALL_EPISODES[frame]),
            )
    write_run(root / "WallNear" / "killed", [0.0], task="WallNear", task_id="octree/WallNear-v0", status=None)
    return root


def table_rows(page: str, heading: str) -> list[list[str]]:
    """The body rows of the first markdown table after ``heading``."""
    lines = page[page.index(heading) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next((i for i in range(start, len(lines)) if not lines[i].startswith("|")), len(lines))
    return [[cell.strip() for cell in line.strip("|").split("|")] for line in lines[start + 2 : end]]


def test_tables_by_cell_and_goal_frame(study: Path, tmp_path: Path) -> None:
    out = tmp_path / "results"
    out.mkdir()
    (out / "stale.png").write_bytes(b"old")
    page = write_results(study, out, command="make repro", commit="abc1234").read_text()

    assert "`make repro`" in page and "commit abc1234" in page
    assert "30 complete of 30 loaded; 1 run directories skipped" in page
    rows = table_rows(page, "## Final test success")
    # Cells in the task order of docs/environments.md, Tasks (RandomDirection first, its cells
    # by name), frames thesis before absolute.
    assert [r[0] for r in rows] == ["RandomDirection dense/discrete", "RandomDirection sparse/continuous", "WallNear"]
    for row, c in zip(rows[:2], (1, 0), strict=True):  # the RandomDirection cells
        for col, frame in zip(row[2:], FRAMES, strict=True):
            values = np.array([final_success(c, frame, s) for s in range(5)]) * 100
            q25, med, q75 = np.quantile(values, [0.25, 0.5, 0.75])
            assert col == f"{med:.0f} [{q25:.0f}, {q75:.0f}]"
    assert rows[2][1:] == ["0 %", "0 [0, 0]", "100 [100, 100]"]
    assert rows[0][1].startswith("< 20 %")

    # write_run's progress has train_success = epoch index: 1 in the last of 2 epochs.
    assert all(r[1:] == ["100 [100, 100]"] * 2 for r in table_rows(page, "## Final training success"))

    evals = {(r[0], r[1]): r for r in table_rows(page, "## Evaluation episodes")}
    # 5 seeds x 1 episode each; no success; 2 and 1 collisions per episode; 3 and 2 steps.
    assert evals[("WallNear", "absolute")][2:6] == ["5", "0 %", "3", "2"]
    assert evals[("WallNear", "thesis")][2:6] == ["5", "0 %", "2", "1"]
    # The absolute episode ends at -4 after a collision: 11.5 m from the goal.
    assert float(evals[("WallNear", "absolute")][6]) == pytest.approx(11.5)

    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == [
        "metrics_wallnear.png",
        "octree_wallnear_absolute.png",
        "octree_wallnear_thesis.png",
        "success_random_direction.png",
        "success_rooms.png",
    ]
    for name in pngs:
        assert f"]({name})" in page
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_help_and_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0 and "--commit" in capsys.readouterr().out
    (tmp_path / "empty").mkdir()
    assert main([str(tmp_path / "empty"), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: no run directories") and err.count("\n") == 1


def test_a_study_of_one_frame_is_tabled_by_what_varies(tmp_path: Path) -> None:
    # A budget study: one task and goal frame, protocol.n_batches 40 and 8, 3 seeds.
    root = tmp_path / "budget"
    for n_batches, success in ((40, 1.0), (8, 0.0)):
        for seed in range(3):
            write_run(
                root / "WallNear" / f"n{n_batches}_{seed}",
                [0.0, success],
                task="WallNear",
                task_id="octree/WallNear-v0",
                seed=seed,
                max_step_size=3.5,
                n_batches=n_batches,
                episodes=pd.DataFrame(WALL_EPISODES["absolute"]),
            )
    out = tmp_path / "results"
    page = write_results(root, out, command="make budget").read_text()

    assert table_rows(page, "## Final test success") == [["WallNear", "0 %", "0 [0, 0] (n=3)", "100 [100, 100] (n=3)"]]
    assert "| protocol.n_batches=8 | protocol.n_batches=40 |" in page  # numeric order, not text order
    assert "(20 episodes, exploration on" in page  # 10 cycles x 2 rollouts
    evals = table_rows(page, "## Evaluation episodes")
    assert [r[1] for r in evals] == ["protocol.n_batches=8", "protocol.n_batches=40"] and "| variant |" in page
    assert "median over 3 seeds" in page
    assert sorted(p.name for p in out.glob("octree_*.png")) == [
        "octree_wallnear_protocol_n_batches_40.png",
        "octree_wallnear_protocol_n_batches_8.png",
    ]


def test_runs_that_record_when_they_solved_get_a_time_to_solve_table(tmp_path: Path) -> None:
    root = tmp_path / "solve"
    # her_fast solves at 10, 20 and 30 updates; her_ddpg at 200 and never.
    for agent, epochs in (("fast", (1, 2, 3)), ("ddpg", (20, None))):
        for seed, epoch in enumerate(epochs):
            costs = dict.fromkeys(("epoch", "updates", "env_steps", "wall_s", "cpu_s"))
            if epoch is not None:
                costs = {"epoch": epoch, "updates": 10 * epoch, "env_steps": 100 * epoch, "wall_s": 1.0 * epoch}
                costs["cpu_s"] = 0.5 * epoch
            write_run(
                root / "WallFar" / f"{agent}_{seed}",
                [0.0, 1.0 if epoch else 0.0],
                task="WallFar",
                task_id="octree/WallFar-v0",
                seed=seed,
                n_batches=8 if agent == "fast" else 40,
                solved={"threshold": 0.9, "patience": 2, **costs},
            )
    page = write_results(root, tmp_path / "out", command="make solve").read_text()
    rows = table_rows(page, "## Time to solve")
    assert "held 0.9" in page
    assert "None: the runs were not evaluated" in page  # no episodes.parquet: no table, no crash
    by_variant = {r[1]: r for r in rows}
    assert by_variant["protocol.n_batches=8"][2:] == [
        "3 / 3",
        "2.0 [1.5, 2.5]",
        "1.0 [0.8, 1.2]",
        "20.0 [15.0, 25.0]",
        "200 [150, 250]",
    ]
    # Half its runs unsolved: the median falls between the solved run and the unsolved one.
    assert by_variant["protocol.n_batches=40"][2] == "1 / 2" and by_variant["protocol.n_batches=40"][3].startswith("-")
