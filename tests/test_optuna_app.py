"""The Optuna sweeper on the real training app (``python -m octosweep``), tiny config:
a study of trials of several seeds, killed mid-trial, resumes and holds their aggregate."""

import json
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pandas as pd
import yaml
from optuna.trial import TrialState
from optuna_toy_app import ROOT, sweep_env

from hydra_plugins.octosweep_optuna_sweeper._impl import counted

TINY = (
    "task=random_direction",
    "epochs=2",
    "protocol.n_cycles=2",
    "protocol.n_batches=2",
    "protocol.n_test_rollouts=2",
    "task.eval_episodes=2",
)


def search(sweep_dir: Path, *overrides: str) -> list[str]:
    return [sys.executable, "-m", "octosweep", "-m", "+search=quick", f"hydra.sweep.dir={sweep_dir}", *TINY, *overrides]


def runs_by_params(sweep_dir: Path) -> dict[float, dict[int, Path]]:
    """actor_lr (a trial's params) -> seed -> run dir: a re-queued trial has a new number but
    its failed one's params, and resumes its runs."""
    found: dict[float, dict[int, Path]] = {}
    for path in sweep_dir.rglob("result.json"):
        config = yaml.safe_load(path.with_name("config.yaml").read_text())
        found.setdefault(config["agent"]["actor_lr"], {})[config["seed"]] = path.parent
    return found


def test_a_killed_study_resumes_and_each_trial_reports_the_median_of_its_seeds(tmp_path):
    """A study of 2 trials x 3 seeds, killed once two seeds have finished: the same command
    trains no finished seed again, and each trial then holds its seeds' values and their
    median, and gave the pruner the median of their test success at each epoch."""
    sweep_dir = tmp_path / "sweep"
    args = (
        "hydra.sweeper.n_trials=2",
        "hydra.sweeper.seeds_per_trial=3",
        "hydra.sweeper.heartbeat_interval=1",
        "hydra.sweeper.grace_period=3",
    )
    # Its own process group: the kill takes the sweeper and the jobs it started, as a lost
    # machine or a cancelled cluster job would.
    proc = subprocess.Popen(
        search(sweep_dir, *args),
        cwd=ROOT,
        env=sweep_env(),
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 240
    while len(list(sweep_dir.rglob("result.json"))) < 2:
        assert proc.poll() is None and time.monotonic() < deadline, "no seed finished"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = {path.parent: path.read_text() for path in sweep_dir.rglob("result.json")}

    resumed = subprocess.run(
        search(sweep_dir, *args), cwd=ROOT, env=sweep_env(), capture_output=True, text=True, timeout=300
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    for run_dir, before in finished.items():
        assert (run_dir / "result.json").read_text() == before  # skipped, not trained again
    results = list(sweep_dir.rglob("result.json"))
    assert len(results) == 6  # 2 trials x 3 seeds, one run dir each
    for path in results:
        assert pd.read_csv(path.with_name("progress.csv")).epoch.tolist() == [1, 2]  # no epoch twice

    study = optuna.load_study(study_name="tune_quick", storage=f"sqlite:///{sweep_dir / 'optuna.db'}")
    budget = counted(study.trials)
    assert len(budget) == 2 and all(t.state == TrialState.COMPLETE for t in budget)
    runs = runs_by_params(sweep_dir)
    for trial in budget:
        seeds = runs[trial.params["agent.actor_lr"]]  # trained with the trial's params
        assert sorted(seeds) == [1000, 1001, 1002]  # the search's seeds, not 0-4
        values = {s: json.loads((d / "result.json").read_text())["objective"]["value"] for s, d in seeds.items()}
        curves = {s: pd.read_csv(d / "progress.csv").test_success.tolist() for s, d in seeds.items()}
        assert {f"seed={s}": v for s, v in values.items()} == {
            k: v for k, v in trial.user_attrs.items() if k.startswith("seed=")
        }
        assert trial.value == statistics.median(values.values())
        # What the pruner saw at each epoch: the median of the three seeds' test success.
        assert trial.intermediate_values == {e: statistics.median(c[e - 1] for c in curves.values()) for e in (1, 2)}
    table = pd.read_csv(sweep_dir / "trials.csv")
    assert {"user_attrs_seed=1000", "user_attrs_seed=1001", "user_attrs_seed=1002"} <= set(table.columns)
