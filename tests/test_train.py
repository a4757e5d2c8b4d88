"""The training app end to end on tiny configs: run directory, resume, skip, determinism."""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import time

import pandas as pd
import pytest
from conftest import ROOT, app_env, run_app, run_command, run_job

from octosweep.run_files import EPISODE_COLUMNS, PROGRESS_COLUMNS
from octosweep.rundir import read_checkpoint


def test_run_directory_holds_everything(tmp_path, tiny):
    run = tmp_path / "run"
    run_app(*tiny, "epochs=2", f"hydra.run.dir={run}")
    progress = pd.read_csv(run / "progress.csv")
    assert list(progress.columns) == PROGRESS_COLUMNS
    assert progress.epoch.tolist() == [1, 2]
    # 2 cycles x 2 envs x T=2 steps per epoch; 2 cycles x 2 batches per epoch.
    assert progress.env_steps.tolist() == [8, 16]
    assert progress.updates.tolist() == [4, 8]
    assert progress.test_success.between(0, 1).all()

    result = json.loads((run / "result.json").read_text())
    assert result["status"] == "complete"
    assert result["final_test_success"] == progress.test_success.iloc[-1]
    assert result["best_test_success"] == progress.test_success.max()
    assert result["objective"]["name"] == "last5_mean"
    assert result["objective"]["value"] == pytest.approx(progress.test_success.mean())
    assert result["command"].startswith("python -m octosweep") and "epochs=2" in result["command"]
    assert {"torch", "stable_baselines3", "gymnasium", "octomap-python"} <= set(result["versions"])
    head = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    assert result["commit"] in (head, f"{head}-dirty")

    state = read_checkpoint(run / "checkpoints" / "last.pt")  # the app's own safe reader
    assert state["epoch"] == 2 and len(state["records"]) == 2
    episodes = pd.read_parquet(run / "episodes.parquet")
    assert list(episodes.columns) == list(EPISODE_COLUMNS)
    assert sorted(episodes.episode.unique()) == [0, 1, 2]
    assert episodes.groupby("episode").t.max().le(1).all()  # T = 2 steps
    assert "goal_frame: absolute" in (run / "config.yaml").read_text()
    assert not list(run.rglob("*.tmp"))


def test_epoch_updates_sizes_an_epoch_in_gradient_steps(tmp_path, tiny):
    # 5 updates an epoch in cycles of 2 batches: 3 cycles (6 updates), whatever n_cycles says.
    run = tmp_path / "run"
    run_job(run, *tiny, "epochs=2", "protocol.n_batches=2", "protocol.epoch_updates=5")
    progress = pd.read_csv(run / "progress.csv")
    assert progress.updates.tolist() == [6, 12]
    assert progress.env_steps.tolist() == [12, 24]  # 3 cycles x 2 envs x T=2 steps


def test_same_seed_same_progress(tmp_path, tiny):
    # In one process: whatever global state the first run leaves must not reach the second.
    frames = []
    for name in ("a", "b"):
        run_job(tmp_path / name, *tiny, "epochs=1", "seed=3", "evaluate=false")
        frames.append(pd.read_csv(tmp_path / name / "progress.csv").drop(columns=["wall_s", "cpu_s"]))
    pd.testing.assert_frame_equal(frames[0], frames[1])
    run_job(tmp_path / "c", *tiny, "epochs=1", "seed=4", "evaluate=false")
    other = pd.read_csv(tmp_path / "c" / "progress.csv").drop(columns=["wall_s", "cpu_s"])
    assert not other.equals(frames[0])


def test_finished_run_is_skipped(tmp_path, tiny, caplog):
    run = tmp_path / "run"
    args = (*tiny, "epochs=1", "evaluate=false")
    run_job(run, *args)
    before = (run / "result.json").read_bytes(), (run / "result.json").stat().st_mtime_ns
    with caplog.at_level(logging.INFO, logger="octosweep.app"):
        run_job(run, *args)
    assert "is finished; skipping it" in caplog.text
    assert ((run / "result.json").read_bytes(), (run / "result.json").stat().st_mtime_ns) == before


def test_sigkill_then_resume_from_last_epoch(tmp_path, capsys):
    run = tmp_path / "run"
    # Slow enough epochs that the kill lands mid-run.
    args = [
        "task=random_direction",
        "epochs=6",
        "protocol.n_cycles=20",
        "protocol.n_batches=10",
        "agent.hidden_size=64",
        "evaluate=false",
        f"hydra.run.dir={run}",
    ]
    proc = subprocess.Popen(
        [sys.executable, "-m", "octosweep", *args],
        cwd=ROOT,
        env=app_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 240
    while not (run / "progress.csv").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    # The same run started again while it goes on: refused in one line naming the holder.
    code, stderr = run_command(capsys, *args)
    assert code == 2 and f"is in use by pid {proc.pid} " in stderr and "Traceback" not in stderr
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    done = len(pd.read_csv(run / "progress.csv"))
    assert 1 <= done < 6, "the kill should land between the first and the last epoch"
    assert not (run / "result.json").exists()
    first = pd.read_csv(run / "progress.csv")

    resumed = run_app(*args)  # the killed process's lock went with it
    assert f"after epoch {done}" in resumed.stdout + resumed.stderr
    progress = pd.read_csv(run / "progress.csv")
    assert progress.epoch.tolist() == [1, 2, 3, 4, 5, 6]
    pd.testing.assert_frame_equal(progress.iloc[:done], first)  # kept, not redone
    assert json.loads((run / "result.json").read_text())["status"] == "complete"


@pytest.mark.parametrize("agent", ["her_td3", "her_sac", "her_tqc", "her_crossq"])
def test_other_agents_train(tmp_path, tiny, agent):
    run = tmp_path / agent
    run_job(run, *tiny, f"agent={agent}", "epochs=1", "evaluate=false")
    assert json.loads((run / "result.json").read_text())["status"] == "complete"


@pytest.mark.parametrize(
    "override, message",
    [
        ("reward_type=shaped", "reward_type"),
        ("goal_frame=egocentric", "goal_frame"),
        ("collision=bounce", "collision"),
        ("step_levels=-1", "step_levels must be a whole number >= 0"),
        ("agent.goal_selection=nearest", "goal_selection"),
        ("curriculum.goal_scale=0", "curriculum.goal_scale must be in (0, 1] or null"),
        ("+task.kwargs.goal_scale=0.5 curriculum.goal_scale=0.25", "task.kwargs.goal_scale must not be set"),
        ("agent.actor_lr=-1", "agent.actor_lr must be > 0"),
        ("epochs=0", "epochs must be >= 1"),
        ("agent.polyak=1.5", "agent.polyak must be in [0, 1)"),
        # RandomDirection's episodes are 2 steps: 2 rollouts a cycle need more than 4 rows.
        ("agent.buffer_size=4", "agent.buffer_size must exceed protocol.rollouts_per_cycle (2) x 2 training steps"),
    ],
)
def test_bad_values_get_one_line_errors(tmp_path, capsys, override, message):
    code, stderr = run_command(capsys, "task=random_direction", *override.split(), f"hydra.run.dir={tmp_path}")
    assert code != 0
    assert message in stderr
    assert "Traceback" not in stderr


def test_two_modes_get_one_line_error(tmp_path, capsys):
    # Hydra refuses -m with --cfg before composing anything, with a ValueError of its own.
    code, stderr = run_command(capsys, "-m", "--cfg", "job", "seed=0,1", f"hydra.sweep.dir={tmp_path}")
    assert code == 2
    assert stderr.startswith("octosweep: error: Only one of --run, --multirun, --cfg") and "drop -m" in stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1


def test_evaluate_command_on_a_finished_run(tmp_path, tiny):
    run = tmp_path / "run"
    run_job(run, *tiny, "epochs=1", "evaluate=false")
    assert not (run / "episodes.parquet").exists()
    proc = subprocess.run(
        [sys.executable, "-m", "octosweep.evaluate", f"run_dir={run}", "episodes=5"],
        cwd=ROOT,
        env=app_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    episodes = pd.read_parquet(run / "episodes.parquet")
    assert episodes.episode.nunique() == 5
    evaluation = json.loads((run / "evaluation.json").read_text())
    assert evaluation["n_episodes"] == 5
    assert evaluation["success_rate"] == episodes.groupby("episode").success.any().mean()

    bad = subprocess.run(
        [sys.executable, "-m", "octosweep.evaluate", f"run_dir={tmp_path / 'none'}"],
        cwd=ROOT,
        env=app_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode == 2 and "not a run directory" in bad.stderr and "Traceback" not in bad.stderr


def test_source_commit_is_dirty_only_for_what_a_run_uses(tmp_path):
    from octosweep.provenance import source_commit

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", "-C", str(tmp_path), "-c", "user.name=t", "-c", "user.email=t@t", *args],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()

    git("init", "-q")
    (tmp_path / "conf").mkdir()
    (tmp_path / "conf" / "config.yaml").write_text("seed: 0\n")
    (tmp_path / "README.md").write_text("text\n")
    git("add", ".")
    git("commit", "-q", "-m", "first")
    head = git("rev-parse", "--short", "HEAD")
    (tmp_path / "README.md").write_text("edited\n")  # docs: the run's code is still HEAD's
    assert source_commit.__wrapped__(tmp_path) == head
    (tmp_path / "conf" / "new.yaml").write_text("x: 1\n")  # an untracked config a run may use
    assert source_commit.__wrapped__(tmp_path) == f"{head}-dirty"
    (tmp_path / "conf" / "new.yaml").unlink()
    (tmp_path / "conf" / "config.yaml").write_text("seed: 1\n")  # a tracked config changed
    assert source_commit.__wrapped__(tmp_path) == f"{head}-dirty"


def test_logger_tensorboard_writes_each_epochs_progress(tmp_path):
    pytest.importorskip("tensorboard", reason="the [tensorboard] extra is not installed")
    from conftest import TINY, run_job
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run_job(tmp_path, *TINY, "epochs=2", "logger=tensorboard")
    progress = pd.read_csv(tmp_path / "progress.csv")
    events = EventAccumulator(str(tmp_path / "tensorboard")).Reload()
    assert {"progress/test_success", "progress/critic_loss", "progress/wall_s"} <= set(events.Tags()["scalars"])
    success = events.Scalars("progress/test_success")
    assert [e.step for e in success] == progress["env_steps"].tolist()
    assert [e.value for e in success] == pytest.approx(progress["test_success"].tolist())
