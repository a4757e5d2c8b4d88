"""``hydra/launcher=mpi``: a job that exits with the requeue code (75: preempted, checkpointed)
while the sweep itself was not signalled is started again and resumes from its checkpoint,
up to ``hydra.launcher.max_requeues`` times; past them it is a failed job, in one line.

Real processes and real signals: the toy app of tests/mpi_workers (a job that waits for a
preemption signal) for the limit, the training app for the resume. The sweep that is itself
signalled requeues nothing: tests/test_mpi_run.py (test_a_stopped_sweep_...).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
from conftest import TINY, app_env
from mpi_workers.launch import ROOT, TIMEOUT_S, child_env
from process_tree import children, kill_all, wait_for

from octosweep.preemption import REQUEUE_EXIT_CODE

TOY_APP = ROOT / "tests" / "mpi_workers" / "toy_app.py"
# Epochs enough that a signal sent once the first is saved lands mid-run (a tenth of a second each).
EPOCHS = 30
RUN = [*TINY, "protocol.n_cycles=3", f"epochs={EPOCHS}", "evaluate=false", "progress_bar=false"]


def sweep(command: list[str], cwd: Path, env: dict[str, str]) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, *command], cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )


def the_job(parent: subprocess.Popen, ready: Path) -> int:
    """The pid of the sweep's one running job, once ``ready`` exists."""
    wait_for(lambda: ready.exists() or parent.poll() is not None, TIMEOUT_S, f"{ready}")
    assert parent.poll() is None, parent.communicate()[0]
    (pid,) = children(parent.pid)
    return pid


def test_a_job_preempted_past_max_requeues_fails_in_one_line(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    command = [str(TOY_APP), "-m", "hydra/launcher=mpi", f"hydra.sweep.dir={sweep_dir}", "hydra.sweep.subdir=${x}"]
    parent = sweep([*command, "x=1", "wait_for_signal=true", "hydra.launcher.max_requeues=1"], tmp_path, child_env())
    started = sweep_dir / "1" / "started"
    jobs = []
    try:
        for _ in range(2):  # the job, then its one requeue
            jobs.append(the_job(parent, started))
            started.unlink()
            os.kill(jobs[-1], signal.SIGTERM)  # the job alone is preempted: it exits 75
        output = parent.communicate(timeout=TIMEOUT_S)[0]
    finally:
        kill_all([parent.pid, *jobs])
    assert jobs[0] != jobs[1]  # started again, as a new process
    assert "#0 was preempted (exit 75): starting it again (requeue 1 of at most 1)" in output
    # Past the limit: a failed job, the sweep's error (not the requeue code: nothing to resume).
    assert parent.returncode not in (0, REQUEUE_EXIT_CODE), output
    line = "job #0 was preempted (exit 75) 2 times, more than hydra.launcher.max_requeues=1; run the sweep again"
    assert line in output and "Traceback" not in output
    assert not started.exists()  # no third start


def test_a_job_killed_outright_is_not_started_again_and_fails_in_one_line(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    command = [str(TOY_APP), "-m", "hydra/launcher=mpi", f"hydra.sweep.dir={sweep_dir}", "hydra.sweep.subdir=${x}"]
    parent = sweep([*command, "x=1", "wait_for_signal=true"], tmp_path, child_env())
    job = 0
    try:
        job = the_job(parent, sweep_dir / "1" / "started")
        os.kill(job, signal.SIGKILL)  # no checkpoint, no exit 75: nothing to resume from here
        output = parent.communicate(timeout=TIMEOUT_S)[0]
    finally:
        kill_all([parent.pid, job])
    assert parent.returncode not in (0, REQUEUE_EXIT_CODE), output
    assert "starting it again" not in output and "Traceback" not in output
    log = sweep_dir / "1" / ".launcher" / "output.log"
    (line,) = [line for line in output.splitlines() if "without a result" in line]
    assert line.startswith("job #0 exited with -9 without a result: ") and line.endswith(f"(see {log})"), line


def test_a_job_preempted_alone_is_started_again_and_resumes(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    command = ["-m", "octosweep", "-m", "hydra/launcher=mpi", *RUN, f"hydra.sweep.dir={sweep_dir}"]
    parent = sweep([*command, "hydra.sweep.subdir=job"], ROOT, app_env())
    run_dir = sweep_dir / "job"
    csv = run_dir / "progress.csv"
    job = 0
    try:
        # Once the job has saved its first epoch, it alone gets SIGTERM (as `kill` or a
        # scheduler preempting that one process would send it).
        job = the_job(parent, csv)
        wait_for(lambda: len(csv.read_text().splitlines()) > 1 or parent.poll() is not None, TIMEOUT_S, "an epoch")
        os.kill(job, signal.SIGTERM)
        output = parent.communicate(timeout=TIMEOUT_S)[0]
    finally:
        kill_all([parent.pid, job])
    assert parent.returncode == 0, output
    assert "#0 was preempted (exit 75): starting it again (requeue 1 of at most 3)" in output
    job_output = (run_dir / ".launcher" / "output.log").read_text()
    assert "preempted" in job_output and "resum" in job_output  # checkpointed on the signal; resumed
    assert json.loads((run_dir / "result.json").read_text())["status"] == "complete"
    # The second start went on from the checkpoint: every epoch once, in order.
    assert pd.read_csv(csv).epoch.tolist() == list(range(1, EPOCHS + 1))
