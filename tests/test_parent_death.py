"""A process that starts runs and is killed outright (SIGKILL) takes them with it: Linux's
parent-death signal (``octosweep.preemption.die_with_parent``) sends each child a preemption
signal, on which it checkpoints and ends, instead of training on as an orphan.

Real processes, real SIGKILLs: a bare parent, a ``hydra/launcher=mpi`` sweep of the toy app
(tests/mpi_workers) and of the training app on 2 MPI ranks, and the front of a 2-rank run.
The deadlines are safety nets, not speed checks. A worker of a study: tests/test_worker.py.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pandas as pd
from conftest import ROOT, TINY, app_env, run_app
from mpi_workers.launch import TIMEOUT_S, child_env
from process_tree import children, command_line, descendants, kill_all, wait_for, wait_gone

TOY_APP = ROOT / "tests" / "mpi_workers" / "toy_app.py"
# Epochs enough that the run is still training when it is killed (a tenth of a second each).
EPOCHS = 30
RUN = [*TINY, "protocol.n_cycles=3", f"epochs={EPOCHS}", "evaluate=false", "progress_bar=false"]

PARENT = """
import subprocess, sys, time
from octosweep.preemption import die_with_parent
child = subprocess.Popen([sys.executable, "-c", sys.argv[1]], preexec_fn=die_with_parent())
print("child", child.pid, flush=True)
time.sleep(600)
"""
CHILD = """
import pathlib, signal, sys, time
signal.signal(signal.SIGTERM, lambda *_: (pathlib.Path(sys.argv[1]).touch(), sys.exit(75)))
print("ready", flush=True)
time.sleep(600)
"""


def test_the_child_of_a_killed_parent_gets_sigterm(tmp_path: Path) -> None:
    marker = tmp_path / "got_sigterm"
    child_code = CHILD.replace("sys.argv[1]", repr(str(marker)))
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, child_code], cwd=ROOT, env=child_env(), stdout=subprocess.PIPE, text=True
    )
    assert parent.stdout is not None
    lines = sorted(parent.stdout.readline().split() for _ in range(2))  # in either order
    assert lines[0][0] == "child" and lines[1] == ["ready"], lines
    child = int(lines[0][1])
    try:
        assert children(parent.pid) == [child]
        parent.kill()
        parent.wait()
        wait_gone([child], TIMEOUT_S)
    finally:
        kill_all([parent.pid, child])
    assert marker.exists()


def test_a_killed_sweep_takes_its_job_with_it(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    parent = subprocess.Popen(
        [sys.executable, str(TOY_APP), "-m", "hydra/launcher=mpi", f"hydra.sweep.dir={sweep_dir}"]
        + ["hydra.sweep.subdir=${x}", "x=1", "wait_for_signal=true"],
        cwd=tmp_path,
        env=child_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    job = 0
    try:
        wait_for(lambda: (sweep_dir / "1" / "started").exists() or parent.poll() is not None, TIMEOUT_S, "the job")
        (job,) = children(parent.pid)
        parent.kill()  # no handler, no chance to pass anything on
        parent.wait()
        wait_gone([job], TIMEOUT_S)
    finally:
        kill_all([parent.pid, job])
    # It ended as a preempted run does (the toy waits 60 s for a signal, then fails without this).
    assert (sweep_dir / "1" / "signalled").exists()


def is_rank(pid: int) -> bool:
    return command_line(pid)[1:3] == ["-m", "mpi4py"]  # python -m mpi4py -m octosweep ...


def _saved_an_epoch(proc: subprocess.Popen, run_dir: Path) -> None:
    csv = run_dir / "progress.csv"
    wait_for(
        lambda: (csv.exists() and len(csv.read_text().splitlines()) > 1) or proc.poll() is not None,
        TIMEOUT_S,
        "the first epoch",
    )
    assert proc.poll() is None, "the run ended before it could be killed"


def test_a_killed_sweep_checkpoints_its_two_rank_job_and_the_same_command_resumes(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    command = ["-m", "hydra/launcher=mpi", "hydra.launcher.ranks=2", *RUN]
    command += [f"hydra.sweep.dir={sweep_dir}", "hydra.sweep.subdir=job"]
    run_dir = sweep_dir / "job"
    parent = subprocess.Popen(
        [sys.executable, "-m", "octosweep", *command],
        cwd=ROOT,
        env=app_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    below: list[int] = []
    try:
        _saved_an_epoch(parent, run_dir)
        below = descendants(parent.pid)  # the job's front, mpiexec, its proxy, the 2 ranks
        assert len([pid for pid in below if is_rank(pid)]) == 2, [command_line(pid) for pid in below]
        parent.kill()
        parent.wait()
        wait_gone(below, TIMEOUT_S)
    finally:
        kill_all([parent.pid, *below])
    # The front got SIGTERM and passed it on: the ranks checkpointed together and ended.
    assert "the ranks checkpointed on a preemption signal" in (run_dir / ".launcher" / "output.log").read_text()
    assert not (run_dir / "result.json").exists()
    run_app(*command)
    assert json.loads((run_dir / "result.json").read_text())["status"] == "complete"
    assert pd.read_csv(run_dir / "progress.csv").epoch.tolist() == list(range(1, EPOCHS + 1))


def test_a_killed_front_takes_its_ranks_with_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    with (tmp_path / "output.log").open("wb") as out:
        front = subprocess.Popen(
            [sys.executable, "-m", "octosweep", "mpi.ranks=2", *RUN, f"hydra.run.dir={run_dir}"],
            cwd=ROOT,
            env=app_env(),
            stdout=out,
            stderr=subprocess.STDOUT,
        )
    below: list[int] = []
    try:
        _saved_an_epoch(front, run_dir)
        below = descendants(front.pid)  # mpiexec, its proxy, the 2 ranks
        assert len([pid for pid in below if is_rank(pid)]) == 2, [command_line(pid) for pid in below]
        front.send_signal(signal.SIGKILL)
        front.wait()
        wait_gone(below, TIMEOUT_S)  # mpiexec got SIGUSR1, passed it to the ranks, and all ended
    finally:
        kill_all([front.pid, *below])
    assert "preempted" in (tmp_path / "output.log").read_text()  # the ranks checkpointed (they log to stdout)
    assert not (run_dir / "result.json").exists()
