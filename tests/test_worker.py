"""Many workers on one study (``python -m octosweep.worker``): real processes on a real
journal file and a real PostgreSQL server (tests/pg_server.py).

The toy app (tests/optuna_toy_app.py) leaves one file ``<trial number>-<pid>`` per job it
starts, so a test counts the job starts of every trial and sees which worker ran it.
"""

import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import optuna
import pytest
import yaml
from optuna.trial import TrialState
from optuna_toy_app import ROOT, sweep_env, worker_command
from pg_server import BIN_DIRS, free_port, postgres_server
from process_tree import children, kill_all, wait_gone

from hydra_plugins.octosweep_optuna_sweeper._impl import SKIPPED_ATTR, counted
from octosweep.storage import open_storage

optuna.logging.set_verbosity(optuna.logging.WARNING)

TOY = ("+hydra.sweeper.params.x='interval(0, 1)'", "hydra.sweeper.pruner.name=none", "epochs=2")
# Where no worker dies, a grace period no stalled heartbeat on a busy machine reaches; where
# one is killed, a short one, so that its trial comes back soon.
LONG_GRACE = ("hydra.sweeper.heartbeat_interval=1", "hydra.sweeper.grace_period=60")
SHORT_GRACE = ("hydra.sweeper.heartbeat_interval=1", "hydra.sweeper.grace_period=5")


@pytest.fixture(params=["journal", "postgresql"])
def storage_url(request, tmp_path) -> Iterator[str]:
    """A journal file in tmp_path, or a database on a PostgreSQL server of its own."""
    if request.param == "journal":
        yield f"journal:{tmp_path / 'study.log'}"
        return
    if not BIN_DIRS:
        pytest.skip("PostgreSQL server binaries not found under /usr/lib/postgresql/*/bin (apt-get install postgresql)")
    with postgres_server() as url:
        yield url


def start_workers(n: int, sweep_dir: Path, *overrides: str) -> list[subprocess.Popen]:
    return [
        subprocess.Popen(
            worker_command(sweep_dir, *overrides),
            env=sweep_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for _ in range(n)
    ]


def finish(workers: list[subprocess.Popen], timeout: float = 180) -> None:
    for proc in workers:
        out = proc.communicate(timeout=timeout)[0]
        assert proc.returncode == 0, out


def job_starts(record: Path) -> list[tuple[int, int]]:
    """(trial number, pid) of every job the toy app started."""
    return sorted((int(n), int(pid)) for n, pid in (path.name.split("-") for path in record.iterdir()))


def load_trials(url: str) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name="octosweep", storage=open_storage(url, "test")).trials


def test_three_workers_run_exactly_n_trials_once_each(tmp_path, storage_url):
    record, n_trials = tmp_path / "record", 6
    workers = start_workers(
        3,
        tmp_path / "sweep",
        *TOY,
        *LONG_GRACE,
        f"hydra.sweeper.storage={storage_url}",
        f"hydra.sweeper.n_trials={n_trials}",
        "hydra.sweeper.n_jobs=4",  # a worker takes one trial at a time whatever the preset says
        "epoch_s=0.5",
        f"record_dir={record}",
    )
    finish(workers)

    every = load_trials(storage_url)
    trials = counted(every)
    assert len(trials) == n_trials and all(t.state == TrialState.COMPLETE for t in trials)
    # A worker that lost the race for the last slot asked one more trial and failed it unrun.
    skipped = [t for t in every if t.number not in {t.number for t in trials}]
    assert all(t.state == TrialState.FAIL and SKIPPED_ATTR in t.user_attrs for t in skipped)
    starts = job_starts(record)
    assert [n for n, _ in starts] == sorted(t.number for t in trials)  # every trial ran once, none twice
    assert {pid for _, pid in starts} == {p.pid for p in workers}  # and every worker took part
    assert len({t.params["x"] for t in trials}) == n_trials
    for t in trials:  # where the sweeper puts a trial's job: the toy's sweep subdir is the job number
        assert (tmp_path / "sweep" / str(t.number) / "epoch.txt").read_text() == "1\n"
    assert yaml.safe_load((tmp_path / "sweep" / "optimization_results.yaml").read_text())["trials"]["complete"] == 6


def test_a_killed_workers_trial_is_requeued_and_the_study_ends_at_n_trials(tmp_path, storage_url):
    record, n_trials = tmp_path / "record", 5
    workers = start_workers(
        3,
        tmp_path / "sweep",
        *TOY,
        *SHORT_GRACE,
        f"hydra.sweeper.storage={storage_url}",
        f"hydra.sweeper.n_trials={n_trials}",
        "epoch_s=0.6",
        f"record_dir={record}",
    )
    victim = workers[0]
    deadline = time.monotonic() + 120
    while not (started := list(record.glob(f"*-{victim.pid}"))):
        assert victim.poll() is None and time.monotonic() < deadline, "the first worker never started a trial"
        time.sleep(0.05)
    killed = int(started[0].name.split("-")[0])
    time.sleep(0.3)  # into the trial's first epoch
    victim.send_signal(signal.SIGKILL)
    victim.wait()
    finish(workers[1:])

    trials = load_trials(storage_url)
    assert trials[killed].state == TrialState.FAIL
    (retry,) = [t for t in trials if t.system_attrs.get("failed_trial") == killed]
    assert retry.state == TrialState.COMPLETE and retry.params == trials[killed].params
    budget = counted(trials)
    assert len(budget) == n_trials and all(t.state == TrialState.COMPLETE for t in budget)
    starts = job_starts(record)
    # No trial started twice; each counted one started, and so did each re-queued one (the
    # killed trial; on a machine busy enough to stall a heartbeat for grace_period, maybe another).
    requeued = {t.system_attrs["failed_trial"] for t in trials if "failed_trial" in t.system_attrs}
    numbers = [n for n, _ in starts]
    assert len(set(numbers)) == len(numbers) and set(numbers) == {t.number for t in budget} | requeued
    assert killed in requeued and dict(starts)[retry.number] != victim.pid


def test_a_killed_worker_takes_the_jobs_it_started_with_it(tmp_path):
    """With hydra/launcher=mpi a worker's jobs are its child processes: SIGKILLed, it leaves
    none of them running (Linux's parent-death signal sends each SIGTERM)."""
    record = tmp_path / "record"
    (worker,) = start_workers(
        1,
        tmp_path / "sweep",
        "+hydra.sweeper.params.x='interval(0, 1)'",
        "hydra.sweeper.pruner.name=none",
        *LONG_GRACE,
        f"hydra.sweeper.storage=journal:{tmp_path / 'study.log'}",
        "hydra.sweeper.n_trials=1",
        "hydra/launcher=mpi",
        "epochs=3600",  # an hour, unless it is stopped
        "epoch_s=1",
        f"record_dir={record}",
    )
    job = 0
    try:
        deadline = time.monotonic() + 120
        while not (started := list(record.glob("*-*")) if record.exists() else []):
            assert worker.poll() is None and time.monotonic() < deadline, "the worker never started a job"
            time.sleep(0.05)
        job = int(started[0].name.split("-")[1])
        assert job in children(worker.pid)  # the job is a process of its own
        worker.send_signal(signal.SIGKILL)
        worker.wait()
        wait_gone([job], 120)
    finally:
        kill_all([worker.pid, job])


def test_the_worker_entry_point_explains_itself():
    proc = subprocess.run(
        [sys.executable, "-m", "octosweep.worker", "--help"], cwd=ROOT, env=sweep_env(), capture_output=True, text=True
    )
    assert proc.returncode == 0 and proc.stdout.startswith("usage: python -m octosweep.worker"), proc.stderr
    assert "journal:<path>" in proc.stdout and "n_trials" in proc.stdout


# --- bad input: one line naming the setting, before any job; nothing finished is lost ------


def finished_journal(tmp_path: Path) -> Path:
    """A journal holding a study with two finished trials, run by one worker."""
    journal, record = tmp_path / "finished" / "study.log", tmp_path / "record0"
    journal.parent.mkdir()
    args = (
        *TOY,
        *LONG_GRACE,
        f"hydra.sweeper.storage=journal:{journal}",
        "hydra.sweeper.n_trials=2",
        f"record_dir={record}",
    )
    finish(start_workers(1, tmp_path / "sweep0", *args))
    return journal


def refused(command: list[str]) -> str:
    """The error line of a worker that must stop at once."""
    proc = subprocess.run(command, env=sweep_env(), capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0, proc.stdout + proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip() and "HYDRA_FULL_ERROR" not in line]
    assert len(lines) == 1, proc.stderr  # one line, no traceback
    return lines[0]


def test_a_storage_that_cannot_be_opened_stops_the_worker_before_any_job(tmp_path):
    record = tmp_path / "record"
    args = (*TOY, "hydra.sweeper.n_trials=2", f"record_dir={record}")
    closed = f"postgresql+psycopg2://postgres@127.0.0.1:{free_port()}/octosweep"
    cases = {
        closed: "Connection refused",
        f"journal:{tmp_path / 'missing' / 'study.log'}": f"directory {tmp_path / 'missing'} does not exist",
        f"journal:{tmp_path}": "is a directory",
    }
    for url, reason in cases.items():
        line = refused(worker_command(tmp_path / "sweep", *args, f"hydra.sweeper.storage={url}"))
        assert line.startswith("hydra.sweeper.storage: ") and reason in line, line
    assert not record.exists()  # no job started


def test_a_journal_on_a_read_only_file_system_is_refused_and_kept(tmp_path):
    if shutil.which("unshare") is None or os.geteuid() != 0:
        pytest.skip("needs root and unshare(1) to mount a read-only file system")
    journal = finished_journal(tmp_path)
    before = journal.read_bytes()
    record = tmp_path / "record"
    # The journal's directory bound read-only, in a mount namespace of the worker's own.
    folder = shlex.quote(str(journal.parent))
    mount = f'mount --bind {folder} {folder} && mount -o remount,bind,ro {folder} && exec "$@"'
    command = worker_command(
        tmp_path / "sweep", *TOY, f"hydra.sweeper.storage=journal:{journal}", "hydra.sweeper.n_trials=4"
    )
    line = refused(
        ["unshare", "--mount", "--propagation", "private", "sh", "-c", mount, "sh", *command, f"record_dir={record}"]
    )
    assert line.startswith("hydra.sweeper.storage: ") and "read-only file system" in line, line
    assert not record.exists()
    assert journal.read_bytes() == before  # the finished trials are all there
    assert [t.state for t in load_trials(f"journal:{journal}")] == [TrialState.COMPLETE] * 2


# --- the real training app --------------------------------------------------------------

TINY_APP = (
    "task=empty_randomized",
    "epochs=1",
    "protocol.n_cycles=2",
    "protocol.n_batches=2",
    "protocol.rollouts_per_cycle=2",
    "protocol.n_test_rollouts=2",
    "agent.n_hidden=1",
    "evaluate=false",
    "hydra.sweeper.pruner.name=none",
    "hydra.launcher.max_parallel=1",
)


def test_workers_of_the_training_app_run_the_study_once_in_the_sweep_dir(tmp_path):
    sweep_dir, journal, n_trials = tmp_path / "sweep", tmp_path / "study.log", 2
    command = [sys.executable, "-m", "octosweep.worker", "+search=quick", f"hydra.sweep.dir={sweep_dir}", *TINY_APP]
    args = (f"hydra.sweeper.storage=journal:{journal}", f"hydra.sweeper.n_trials={n_trials}")
    workers = [
        subprocess.Popen([*command, *args], cwd=ROOT, env=sweep_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        for _ in range(2)
    ]
    finish(workers, timeout=600)

    study = optuna.load_study(study_name="tune_quick", storage=open_storage(f"journal:{journal}", "test"))
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * n_trials
    runs = {}
    for result in sweep_dir.rglob("result.json"):
        config = yaml.safe_load(result.with_name("config.yaml").read_text())
        runs[config["trial"]["number"]] = config
        # The run dir is where the sweep puts it (hydra.sweep.subdir), trained with the trial's params.
        assert result.parent.relative_to(sweep_dir).parts[0] == config["task"]["name"]
        trial = study.trials[config["trial"]["number"]]
        assert config["agent"]["actor_lr"] == trial.params["agent.actor_lr"]
    assert sorted(runs) == list(range(n_trials))  # one run dir per trial
