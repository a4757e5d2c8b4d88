"""``mpi.ranks=N`` relaunch and its fault handling, and the ``hydra/launcher=mpi`` plugin.

They run a small Hydra app (tests/mpi_workers/toy_app.py) that uses octosweep's relaunch, so
each test costs a few process starts rather than a training run.
"""

from __future__ import annotations

import json
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from hydra.core.utils import JobReturn, JobStatus
from mpi_workers.launch import ROOT, TIMEOUT_S, child_env

from octosweep.jobs import RETURN_FILE, child_overrides, is_parent_only
from octosweep.mpi_run import APP_ERROR_PREFIX, MPI_ABORT_PREFIX, HeldLines

TOY_APP = ROOT / "tests" / "mpi_workers" / "toy_app.py"


def toy(*overrides: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(TOY_APP), *overrides],
        cwd=cwd,
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )


def test_relaunch_trains_on_two_ranks_in_one_run_dir(tmp_path: Path) -> None:
    run_dir = tmp_path / "run,with=odd chars"
    proc = toy("mpi.ranks=2", "x=5", f"hydra.run.dir='{run_dir}'", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((run_dir / "toy_result.json").read_text()) == {"value": 10.0, "size": 2}
    # The front wrote .hydra/ once; the ranks were told not to write their own.
    assert (run_dir / ".hydra" / "overrides.yaml").read_text().split() == ["-", "mpi.ranks=2", "-", "x=5"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [run_dir.name]


def test_a_raising_rank_ends_the_job_and_is_named(tmp_path: Path) -> None:
    # Rank 0 waits in a collective that rank 1 never joins: only the abort ends it, so the
    # subprocess timeout (a hang) is the failure signal.
    proc = toy("mpi.ranks=2", "fail_rank=1", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode != 0
    assert "RuntimeError: rank 1 failed: ValueError: toy failure on rank 1" in proc.stderr


def test_a_killed_rank_ends_the_job(tmp_path: Path) -> None:
    proc = toy("mpi.ranks=2", "kill_rank=0", f"hydra.run.dir={tmp_path / 'run'}", cwd=tmp_path)
    assert proc.returncode != 0
    assert "no rank reported an error" in proc.stderr


def test_the_ranks_error_lines_are_held_back_and_the_rest_passes_at_once() -> None:
    stream = (
        b"[INFO] - epoch 1\n 10%|#  \r 20%|## \r"  # a progress bar redraws its line
        b"octosweep: error: /r/checkpoints/last.pt: truncated\n"
        b"Abort(2) on node 1 (rank 1 in comm 0): application called MPI_Abort(MPI_COMM_WORLD, 2)\n"
        b"A line that only starts like one\noctosweep: errand\n"
    )
    kept = b"[INFO] - epoch 1\n 10%|#  \r 20%|## \rA line that only starts like one\noctosweep: errand\n"
    held = stream[len(b"[INFO] - epoch 1\n 10%|#  \r 20%|## \r") : stream.index(b"A line")]
    for size in (1, 7, len(stream)):  # however mpiexec's output is cut into chunks
        relay = HeldLines((APP_ERROR_PREFIX, MPI_ABORT_PREFIX))
        assert b"".join(relay.feed(stream[i : i + size]) for i in range(0, len(stream), size)) == kept
        assert relay.end() == held
    relay = HeldLines((APP_ERROR_PREFIX,))
    assert relay.feed(b" 30%|###") == b" 30%|###"  # passed on before its line ends
    assert relay.feed(b"#\roctosweep: error: cut") == b"#\r"
    assert relay.end() == b"octosweep: error: cut\n"


def test_rank_count_contradicting_mpiexec_is_an_error(tmp_path: Path) -> None:
    from mpi_workers.launch import mpirun

    proc = mpirun([str(TOY_APP), "mpi.ranks=3", f"hydra.run.dir={tmp_path}"])
    assert proc.returncode != 0
    assert "mpi.ranks=3 but this job was started on 2 MPI ranks" in proc.stderr


def test_child_overrides_drop_the_parents_hydra_settings() -> None:
    hydra = [
        "hydra.mode=MULTIRUN",
        "hydra/launcher=mpi",
        "hydra.launcher.max_parallel=2",
        "hydra.sweep.dir=x",
        "hydra.job.chdir=true",
        "+hydra.job.env_set.A=1",
    ]
    assert [o for o in hydra if not is_parent_only(o)] == ["hydra.job.chdir=true", "+hydra.job.env_set.A=1"]
    assert child_overrides(["seed=1"], hydra, "/r")[-1] == "hydra.run.dir='/r'"


def job_returns(sweep_dir: Path) -> dict[str, JobReturn]:
    """Each job's JobReturn as its child process left it, keyed by the job's overrides."""
    found = {}
    for path in sweep_dir.glob(f"*/{RETURN_FILE}"):
        with path.open("rb") as f:
            ret = pickle.load(f)
        found[" ".join(ret.overrides)] = ret
    return found


def multirun(tmp_path: Path, *overrides: str) -> tuple[subprocess.CompletedProcess, dict[str, JobReturn]]:
    sweep_dir = tmp_path / "sweep"
    proc = toy(
        "-m",
        "hydra/launcher=mpi",
        f"hydra.sweep.dir={sweep_dir}",
        "hydra.sweep.subdir=${hydra.job.num}",
        *overrides,
        cwd=tmp_path,
    )
    return proc, job_returns(sweep_dir)


def test_multirun_with_a_failing_job_finishes_the_others(tmp_path: Path) -> None:
    proc, returns = multirun(tmp_path, "hydra.launcher.max_parallel=3", "x=1,2,3")
    # Hydra's basic sweeper re-raises the failed job's error once the batch is done.
    assert proc.returncode != 0
    assert "job x=2 fails" in proc.stderr
    assert sorted(returns) == ["x=1", "x=2", "x=3"]
    assert (returns["x=1"].status, returns["x=1"].return_value) == (JobStatus.COMPLETED, 1.0)
    assert returns["x=2"].status is JobStatus.FAILED
    assert isinstance(returns["x=2"]._return_value, ValueError)
    # What the Optuna sweeper maps to PRUNED crosses the process boundary as itself.
    assert returns["x=3"].status is JobStatus.FAILED
    assert isinstance(returns["x=3"]._return_value, optuna.TrialPruned)
    # The launcher's log says which of the two a FAILED job was.
    assert "#0 COMPLETED in" in proc.stdout and "#1 FAILED in" in proc.stdout and "#2 PRUNED in" in proc.stdout


def test_multirun_on_two_ranks_per_job(tmp_path: Path) -> None:
    # A rank's fault fails its job only; the job after it still runs.
    proc, returns = multirun(tmp_path, "hydra.launcher.ranks=2", "x=4", "fail_rank=1,null")
    assert sorted(returns) == ["x=4 fail_rank=1 mpi.ranks=2", "x=4 fail_rank=null mpi.ranks=2"]
    ok, failed = returns["x=4 fail_rank=null mpi.ranks=2"], returns["x=4 fail_rank=1 mpi.ranks=2"]
    assert (ok.status, ok.return_value) == (JobStatus.COMPLETED, 8.0)
    assert failed.status is JobStatus.FAILED
    assert "rank 1 failed: ValueError: toy failure on rank 1" in str(failed._return_value)
    assert proc.returncode != 0


def test_a_stopped_sweep_stops_its_jobs_and_starts_no_more(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    command = [str(TOY_APP), "-m", "hydra/launcher=mpi", f"hydra.sweep.dir={sweep_dir}", "hydra.sweep.subdir=${x}"]
    parent = subprocess.Popen(
        [sys.executable, *command, "x=1,4", "wait_for_signal=true"],
        cwd=tmp_path,
        env=child_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    deadline = time.monotonic() + TIMEOUT_S
    while not (sweep_dir / "1" / "started").exists() and time.monotonic() < deadline and parent.poll() is None:
        time.sleep(0.1)
    (sweep_dir / "1" / "started").unlink()
    parent.send_signal(signal.SIGTERM)  # to the sweep alone, as `kill <pid>` or a scheduler sends it
    output = parent.communicate(timeout=TIMEOUT_S)[0].decode()
    assert parent.returncode == 75, output  # the requeue code: the same command resumes
    assert (sweep_dir / "1" / "signalled").exists()  # the running job got the signal
    assert not (sweep_dir / "4").exists()  # and the next one never started
    # The job exited 75 too, but on the sweep's signal: the sweep is requeued, not the job.
    assert not (sweep_dir / "1" / "started").exists() and "starting it again" not in output
    assert "stopped by signal 15" in output


def test_jobs_sharing_a_run_dir_are_refused(tmp_path: Path) -> None:
    proc, returns = multirun(tmp_path, "hydra.sweep.subdir=same", "x=1,4")
    assert proc.returncode != 0 and not returns
    assert "jobs #0 and #1 would share the run directory" in proc.stderr


def test_launcher_settings_are_checked() -> None:
    from hydra_plugins.octosweep_mpi_launcher.launcher import MpiLauncher

    with pytest.raises(ValueError, match="max_parallel"):
        MpiLauncher(max_parallel=0)
    with pytest.raises(ValueError, match="max_requeues must be at least 0"):
        MpiLauncher(max_requeues=-1)
