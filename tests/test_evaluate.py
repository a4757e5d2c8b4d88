"""Evaluation episodes (octosweep.evaluate) against the plain gymnasium definition: N single
``gym.make`` envs, each reset with its own evaluation seed and stepped until its episode ends."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
from conftest import TINY, run_app, run_job

import envs
from analysis.load import load_runs
from analysis.planner import planner_lookup
from analysis.report import build_report
from analysis.transfer import evaluations, per_seed, transfer_matrix, transfer_table
from octosweep.config import compose
from octosweep.distributed import LocalComm
from octosweep.environment import env_kwargs
from octosweep.evaluate import episode_success, main, run_episodes, target_name
from octosweep.rundir import RunDir
from octosweep.seeding import EVAL_STREAM, stream_seed
from octosweep.trainer import Trainer


def single_env_episodes(agent: Any, cfg, n_episodes: int, seed: int) -> pd.DataFrame:
    """The reference: one ``gym.make`` env per episode, stepped while its episode runs."""
    envs_ = [
        gym.make(cfg.task.id, max_episode_steps=cfg.task.max_episode_steps, **env_kwargs(cfg))
        for _ in range(n_episodes)
    ]
    obs = [env.reset(seed=stream_seed(seed, EVAL_STREAM, i))[0] for i, env in enumerate(envs_)]
    max_step = float(envs_[0].unwrapped.max_step_size)
    rows: list[dict[str, Any]] = []
    running, t = list(range(n_episodes)), 0
    while running:
        actions = agent.act({key: np.stack([obs[i][key] for i in running]) for key in obs[0]}, deterministic=True)
        still = []
        for action, i in zip(actions, running, strict=True):
            base = envs_[i].unwrapped
            position, goal, desired = base.position.copy(), base.goal.copy(), obs[i]["desired_goal"]
            offset = action * max_step
            obs[i], _, terminated, truncated, info = envs_[i].step(action)
            rows.append(
                dict(
                    episode=i,
                    t=t,
                    x=position[0],
                    y=position[1],
                    z=position[2],
                    ax=offset[0],
                    ay=offset[1],
                    az=offset[2],
                    goal_x=goal[0],
                    goal_y=goal[1],
                    goal_z=goal[2],
                    dg_x=desired[0],
                    dg_y=desired[1],
                    dg_z=desired[2],
                    collision=bool(info["collision"]),
                    distance=float(info["distance"]),
                    success=bool(info["is_success"]),
                )
            )
            if not (terminated or truncated):
                still.append(i)
        running, t = still, t + 1
    for env in envs_:
        env.close()
    return pd.DataFrame(rows)


@pytest.mark.parametrize(
    "overrides, n",
    [
        # RandomDirection with a wide goal ball: some episodes succeed after their first step.
        (("+task.kwargs.distance_threshold=1.5",), 24),
        # A room where a collision ends the episode: episodes of 1 to 6 steps; SAC's deterministic actions.
        (
            (
                "task=empty_randomized",
                "task.max_episode_steps=6",
                "+task.kwargs.end_on_collision=true",
                "agent=her_sac",
            ),
            12,
        ),
        # The same with blocked moves that slide: the top-level key reaches both kinds of env.
        (
            (
                "task=empty_randomized",
                "task.max_episode_steps=6",
                "+task.kwargs.end_on_collision=true",
                "collision=slide",
            ),
            12,
        ),
    ],
)
def test_evaluation_episodes_are_the_single_env_episodes(overrides, n):
    cfg = compose(*TINY, *overrides)
    trainer = Trainer(cfg, LocalComm(), seed=0)
    trainer.run_epoch()  # a trained policy, normaliser included
    frame, max_step = run_episodes(trainer.agent, cfg, n, seed=5)
    expected = single_env_episodes(trainer.agent, cfg, n, seed=5)
    trainer.close()
    assert max_step == trainer.train_env.max_step_size
    assert trainer.train_env.octree.task.collision == cfg.collision
    assert sorted(frame.episode.unique()) == list(range(n))
    assert frame.groupby("episode").t.max().nunique() > 1  # episodes of different lengths
    pd.testing.assert_frame_equal(frame, expected)


def assert_single_env_episodes(run: Path, out: Path, n_episodes: int, *target: str) -> None:
    """``out``'s episodes are those of ``run``'s policy on the single envs of the task that
    ``target`` composes to, with the run's own env settings."""
    trainer = Trainer.from_run_dir(RunDir(run))
    cfg = trainer.cfg.copy()
    cfg.task = compose(*target).task
    expected = single_env_episodes(trainer.agent, cfg, n_episodes, seed=trainer.cfg.seed)
    trainer.close()
    pd.testing.assert_frame_equal(pd.read_parquet(out / "episodes.parquet"), expected)


def test_zero_shot_evaluation_on_other_tasks_and_maps(tmp_path, capsys):
    """``task=NAME`` evaluates a run's policy on a task it never trained on: the episodes of
    that task's envs (the single-env reference), with the run's own frame and observation,
    into transfer/<task>/, the run's own evaluation untouched."""
    run = tmp_path / "run"
    run_job(run, *TINY, "task=empty_randomized", "goal_frame=relative", "epochs=1", "evaluate=false")
    assert main([f"run_dir={run}", "task=wall_near", "task.max_episode_steps=8", "episodes=4"]) == 0
    out = run / "transfer" / "WallNear"
    assert str(out) in capsys.readouterr().out
    assert not (run / "episodes.parquet").exists()
    assert_single_env_episodes(run, out, 4, "task=wall_near", "task.max_episode_steps=8")
    evaluation = json.loads((out / "evaluation.json").read_text())
    assert evaluation["task_id"] == "octree/WallNear-v0" and evaluation["env_kwargs"]["goal_frame"] == "relative"

    # A map file as the target: the office scan, start and goal drawn in its free space.
    bt = Path(envs.__file__).parent / "data" / "geb079.bt"
    assert main([f"run_dir={run}", "task=map", f"task.kwargs.map={bt}", "task.max_episode_steps=5", "episodes=2"]) == 0
    (folder,) = (run / "transfer").glob("Map,*")  # named by the map it was given
    assert folder.name == target_name("Map", [f"task.kwargs.map={bt}"])
    assert pd.read_parquet(folder / "episodes.parquet").episode.nunique() == 2


def test_a_raycast_policy_flies_a_map_its_voxel_twin_cannot(tmp_path):
    """With ``observation_type=raycast`` every map gives 26 rays: a room's policy flies Office
    (whose voxel observation has 130 values, test_a_bad_target_is_one_line), with the run's
    own ray range, as Office's single envs with those rays would."""
    run = tmp_path / "run"
    settings = ("observation_type=raycast", "ray_range=3", "goal_frame=relative")
    run_job(run, *TINY, "task=empty_randomized", *settings, "epochs=1", "evaluate=false")
    assert main([f"run_dir={run}", "task=office", "task.max_episode_steps=6", "episodes=2"]) == 0
    out = run / "transfer" / "Office"
    assert json.loads((out / "evaluation.json").read_text())["env_kwargs"]["ray_range"] == 3
    assert_single_env_episodes(run, out, 2, "task=office", "task.max_episode_steps=6")


def test_transfer_matrix_reads_each_seeds_own_and_zero_shot_episodes(tmp_path):
    """The report's transfer matrix: a row per training task, a column per target (the run's
    own task from its evaluation, others from transfer/), each cell over the seeds."""
    sweep = tmp_path / "sweep"
    for seed in (0, 1):
        run = sweep / f"seed{seed}"
        run_job(run, *TINY, "task=empty_randomized", "task.max_episode_steps=8", "epochs=1", f"seed={seed}")
        assert main([f"run_dir={run}", "task=wall_near", "task.max_episode_steps=8", "episodes=4"]) == 0
    runset = load_runs([sweep])
    runs = runset.runs.assign(variant="her_ddpg")
    seeds = per_seed(evaluations(runs, runset.episodes), planner_lookup())
    assert sorted(zip(seeds["run"], seeds["target"], strict=True)) == [
        (run, target) for run in sorted(runs["run"]) for target in ("EmptyRandomized", "WallNear")
    ]
    for row in seeds.itertuples():
        folder = Path(runs.set_index("run").loc[row.run, "path"])
        folder = folder if row.target == "EmptyRandomized" else folder / "transfer" / row.target
        episodes = pd.read_parquet(folder / "episodes.parquet")
        assert row.episodes == episodes.episode.nunique() == (3 if row.target == "EmptyRandomized" else 4)
        assert row.success == episode_success(episodes).mean()
        assert row.collisions == episodes.groupby("episode").collision.sum().mean()
        assert 0 <= row.spl <= row.success  # SPL counts successes only, each at most 1
    table = transfer_table(seeds, runs, n_boot=200)
    assert table["seeds"].tolist() == [2, 2]
    assert (table["success_low"] <= table["success"]).all() and (table["success"] <= table["success_high"]).all()
    matrix = transfer_matrix(table)
    assert list(matrix.columns) == ["trained_on", "EmptyRandomized", "WallNear"]
    assert matrix["trained_on"].tolist() == ["EmptyRandomized / her_ddpg"]
    assert "(2 seeds)" in matrix["WallNear"].iloc[0]
    page = build_report([sweep], tmp_path / "report", n_boot=200, max_octree_plots=0).read_text()
    assert page.count('data-table="transfer"') == 1 and "WallNear" in page


@pytest.mark.parametrize(
    "settings, message",
    [
        (["task=nowhere"], "bad target 'task=nowhere': In 'config': Could not find 'task/nowhere'"),
        (["task.max_episode_steps=5"], "task.KEY=VALUE needs task=NAME"),
        # Office's observation reads more layers of its larger tree than a room's.
        (["task=office"], "task Office gives observation of shape (130,), the policy reads (26,)"),
    ],
)
def test_a_bad_target_is_one_line(tmp_path, capsys, settings, message):
    run = tmp_path / "run"
    run_job(run, *TINY, "epochs=1", "evaluate=false")
    try:
        code = main([f"run_dir={run}", *settings])
    except SystemExit as exit_:
        code = exit_.code
    err = capsys.readouterr().err
    # The error's one line (argparse's usage line before it, for a mistake in the arguments).
    assert code == 2 and message in err.strip().splitlines()[-1] and "Traceback" not in err


# --- transfer targets of a run (the `transfer` key) ---------------------------------------

NEAR = "task=wall_near task.max_episode_steps=8"


def test_a_run_evaluates_its_transfer_targets_as_the_command_does(tmp_path):
    run = tmp_path / "run"
    run_job(run, *TINY, "task=empty_randomized", "epochs=1", "evaluate=false", f"transfer=['{NEAR}']",
            "transfer_episodes=3")  # fmt: skip
    near = run / "transfer" / "WallNear"
    by_the_run = pd.read_parquet(near / "episodes.parquet")
    assert json.loads((near / "evaluation.json").read_text())["n_episodes"] == 3
    assert sorted(by_the_run.episode.unique()) == [0, 1, 2] and by_the_run.t.max() <= 7
    assert main([f"run_dir={run}", *NEAR.split(), "episodes=3"]) == 0  # the same folder, written again
    pd.testing.assert_frame_equal(pd.read_parquet(near / "episodes.parquet"), by_the_run)

    # A target added to the finished run: evaluated without training again, the others kept.
    progress, written = (run / "progress.csv").read_text(), (near / "episodes.parquet").stat().st_mtime_ns
    run_job(run, *TINY, "task=empty_randomized", "epochs=1", "evaluate=false",
            f"transfer=['{NEAR}','task=empty_deterministic']", "transfer_episodes=3")  # fmt: skip
    assert (run / "progress.csv").read_text() == progress
    assert (near / "episodes.parquet").stat().st_mtime_ns == written
    assert json.loads((run / "transfer" / "EmptyDeterministic" / "evaluation.json").read_text())["n_episodes"] == 3


@pytest.mark.parametrize(
    "target, message",
    [
        ("office", "a target is 'task=NAME [task.KEY=VALUE ...]', got 'office'"),
        ("task=wall_near seed=3", "a target is 'task=NAME [task.KEY=VALUE ...]', got 'task=wall_near seed=3'"),
        ("task=nowhere", "bad target 'task=nowhere'"),
        ("task=office", "task Office gives observation of shape (130,), the policy reads (26,)"),
    ],
)
def test_a_bad_transfer_target_stops_the_run_before_it_trains(tmp_path, target, message):
    run = tmp_path / "run"
    with pytest.raises(ValueError, match=re.escape(message)):
        run_job(run, *TINY, "epochs=1", f"transfer=['{target}']")
    assert not (run / "progress.csv").exists()


def test_the_app_process_evaluates_a_transfer_target(tmp_path):
    # In a process the app's own Hydra composes the target (in-process tests compose it apart).
    run = tmp_path / "run"
    run_app(*TINY, "task=empty_randomized", "epochs=1", "evaluate=false", f"transfer=['{NEAR}']",
            "transfer_episodes=2", f"hydra.run.dir={run}")  # fmt: skip
    assert json.loads((run / "transfer" / "WallNear" / "evaluation.json").read_text())["n_episodes"] == 2
    bad = run_app(*TINY, "epochs=1", "transfer=[office]", f"hydra.run.dir={tmp_path / 'bad'}", check=False)
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines() == [
        "octosweep: error: transfer: a target is 'task=NAME [task.KEY=VALUE ...]', got 'office'"
    ]
