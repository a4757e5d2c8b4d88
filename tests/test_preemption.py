"""Preemption for real: the signals SLURM and submitit send, from outside, to a real run
process (1 rank) and to the front process of a real 2-rank job (which passes them on through
mpich's mpiexec); and a SIGKILL. Each run then resumes with the same command and writes the
progress.csv of a run never stopped.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from conftest import ROOT, TINY, app_env, run_app, run_job

from octosweep.preemption import REQUEUE_EXIT_CODE, PreemptionGuard
from octosweep.rundir import RunDir, point_of, read_checkpoint

# Long enough in epochs that a signal sent once the first epoch is saved lands mid-run.
EPOCHS = 8
RUN = [*TINY, "protocol.n_cycles=3", f"epochs={EPOCHS}", "evaluate=false", "progress_bar=false"]
TIMEOUT_S = 300


def progress(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "progress.csv").drop(columns=["wall_s", "cpu_s"])


def start(run_dir: Path, *overrides: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "octosweep", *RUN, *overrides, f"hydra.run.dir={run_dir}"],
        cwd=ROOT,
        env=app_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def signal_mid_run(proc: subprocess.Popen, run_dir: Path, signum: int) -> tuple[int, str]:
    """Send ``signum`` once the run saved its first epoch; its exit code and output."""
    deadline = time.monotonic() + TIMEOUT_S
    csv = run_dir / "progress.csv"
    while not (csv.exists() and len(csv.read_text().splitlines()) > 1):
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, "the run saved no epoch in time"
        time.sleep(0.02)
    proc.send_signal(signum)
    output, _ = proc.communicate(timeout=TIMEOUT_S)
    return proc.returncode, output


def test_sigterm_on_one_rank_checkpoints_exits_for_requeue_and_resumes_exactly(tmp_path):
    run_dir = tmp_path / "run"
    code, output = signal_mid_run(start(run_dir), run_dir, signal.SIGTERM)
    assert code == REQUEUE_EXIT_CODE, output
    assert "preempted" in output and not (run_dir / "result.json").exists()
    epoch, _ = point_of(read_checkpoint(RunDir(run_dir).checkpoint))
    assert 1 <= epoch < EPOCHS
    run_app(*RUN, f"hydra.run.dir={run_dir}")

    reference = tmp_path / "uninterrupted"
    run_job(reference, *RUN)
    pd.testing.assert_frame_equal(progress(run_dir), progress(reference))


def test_a_sigkilled_run_resumes_exactly(tmp_path):
    run_dir = tmp_path / "run"
    code, _ = signal_mid_run(start(run_dir), run_dir, signal.SIGKILL)  # in the middle of anything
    assert code == -signal.SIGKILL
    run_app(*RUN, f"hydra.run.dir={run_dir}")

    reference = tmp_path / "uninterrupted"
    run_job(reference, *RUN)
    pd.testing.assert_frame_equal(progress(run_dir), progress(reference))


def test_sigusr2_to_the_front_of_two_ranks_checkpoints_every_rank_and_resumes_exactly(tmp_path):
    """submitit's signal: mpiexec, which dies of it, lives through it (the front starts it with
    SIGUSR2 ignored) and passes on the front's SIGUSR1 (as it would SIGTERM) to the ranks."""
    run_dir = tmp_path / "run"
    code, output = signal_mid_run(start(run_dir, "mpi.ranks=2"), run_dir, signal.SIGUSR2)
    assert code == REQUEUE_EXIT_CODE, output
    head = read_checkpoint(RunDir(run_dir).checkpoint)
    point = point_of(head)
    assert head["ranks"] == 2 and 1 <= point[0] < EPOCHS
    rank1 = read_checkpoint(RunDir(run_dir).rank_checkpoint(1, point))
    assert (point_of(rank1), rank1["rank"]) == (point, 1)
    assert rank1["replay"]["pos"] == head["replay"]["pos"] > 0  # each rank's own buffer
    run_app(*RUN, "mpi.ranks=2", f"hydra.run.dir={run_dir}")

    reference = tmp_path / "uninterrupted"
    run_app(*RUN, "mpi.ranks=2", f"hydra.run.dir={reference}")
    pd.testing.assert_frame_equal(progress(run_dir), progress(reference))
    # Only the newest set is left once the run is finished, its replay chunks included.
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == [
        "last.pt",
        RunDir(run_dir).rank_checkpoint(1, (EPOCHS, 0)).name,
        "replay",
    ]
    listed = read_checkpoint(RunDir(run_dir).checkpoint)["replay"]["chunks"]
    assert sorted(p.name for p in (run_dir / "checkpoints" / "replay").iterdir()) == sorted(
        RunDir(run_dir).replay_chunk(rank, *chunk).name for rank in (0, 1) for chunk in listed
    )


def test_a_saved_rank_ignores_late_signals_where_only_the_default_was_there():
    # MPICH's proxy sends SIGUSR1 to every live rank once one has exited (after its checkpoint,
    # with the requeue code): the default action would kill a rank that has saved the run too.
    before = {signum: signal.getsignal(signum) for signum in (signal.SIGUSR1, signal.SIGUSR2)}

    def theirs(signum, frame):  # a handler installed by someone else (submitit's SIGUSR2)
        pass

    signal.signal(signal.SIGUSR1, signal.SIG_DFL)
    signal.signal(signal.SIGUSR2, theirs)
    try:
        guard = PreemptionGuard().__enter__()
        os.kill(os.getpid(), signal.SIGTERM)
        assert guard.signum == signal.SIGTERM
        with pytest.raises(SystemExit) as stopped:
            guard.end_preempted(ignore=(signal.SIGUSR1, signal.SIGUSR2))
        assert stopped.value.code == REQUEUE_EXIT_CODE
        assert signal.getsignal(signal.SIGUSR1) == signal.SIG_IGN  # the default was there: ignored now
        assert signal.getsignal(signal.SIGUSR2) is theirs  # someone else's handler stays theirs
        assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # not asked for: restored
        os.kill(os.getpid(), signal.SIGUSR1)  # a late copy: nothing happens
    finally:
        for signum, handler in before.items():
            signal.signal(signum, handler)
