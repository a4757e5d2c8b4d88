"""``hydra/launcher=slurm`` on a real one-node SLURM (tests/slurm_cluster.py: slurmctld,
slurmd and munged on localhost), and ``slurm_local``, which needs none.

The SLURM tests skip, with the reason, only where Debian's ``slurm-wlm`` and ``munge`` are
not installed; ``slurm_local`` then still covers the launcher's own logic (run directories,
skipping finished runs, its checks).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Iterator

import pandas as pd
import pytest
from conftest import ROOT, TINY, app_env, run_app
from slurm_cluster import Cluster, missing_programs, slurm_cluster
from test_mpi_app import assert_complete_on_two_ranks

# One epoch, no evaluation: the jobs' own cost is a few seconds.
FAST = [*TINY, "epochs=1", "evaluate=false"]


# A busy machine starts a job's Python slowly; a hung job still ends the test.
TIMEOUT_S = 600


@pytest.fixture(scope="session")
def slurm() -> Iterator[Cluster]:
    missing = missing_programs()
    if missing:
        pytest.skip(f"SLURM not installed (no {', '.join(missing)}): apt-get install slurm-wlm munge")
    with slurm_cluster() as running:
        yield running


@pytest.fixture
def cluster(slurm: Cluster) -> Iterator[Cluster]:
    """The session's cluster, with no job of this test left in it afterwards."""
    yield slurm
    subprocess.run(["scancel", "--full", "--quiet", "--user=root"], capture_output=True, timeout=60)


def results(sweep: Path) -> dict[str, str]:
    """Each run directory's name -> its result.json, as text."""
    return {p.parent.name: p.read_text() for p in sweep.glob("*/*/result.json")}


def run_dirs(sweep: Path) -> list[str]:
    return sorted(p.parent.name for p in sweep.glob("*/*/config.yaml"))


def assert_same_dirs_as_the_basic_launcher(sweep: Path, launcher: list[str]) -> None:
    """Two seeds trained by Hydra's basic launcher, then four through ``launcher`` in the
    same sweep dir: the first two are found finished and skipped (their dirs have the same
    names), the other two complete, and no other directory appears."""
    run_app("-m", *FAST, "seed=0,1", f"hydra.sweep.dir={sweep}", timeout=TIMEOUT_S)
    before = results(sweep)
    assert len(before) == 2
    run_app("-m", *launcher, *FAST, "seed=0,1,2,3", f"hydra.sweep.dir={sweep}", timeout=TIMEOUT_S)
    after = results(sweep)
    assert len(after) == 4 and run_dirs(sweep) == sorted(after)
    assert {name: after[name] for name in before} == before  # skipped, not trained again
    assert sorted(json.loads(r)["seed"] for r in after.values()) == [0, 1, 2, 3]
    assert all(json.loads(r)["status"] == "complete" for r in after.values())
    for name in before:
        (log,) = sweep.glob(f"*/{name}/*.log")
        assert "is finished; skipping it" in log.read_text()


def submission_scripts(sweep: Path) -> list[str]:
    return [p.read_text() for p in sorted(sweep.glob(".submitit/*/*_submission.sh"))]


def test_four_jobs_through_sbatch_have_the_basic_launchers_run_dirs(cluster: Cluster, tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    assert_same_dirs_as_the_basic_launcher(
        sweep, ["hydra/launcher=slurm", f"hydra.launcher.partition={cluster.partition}"]
    )
    (script,) = submission_scripts(sweep)  # one array of 4
    assert "#SBATCH --array=0-3%" in script and f"#SBATCH --partition={cluster.partition}" in script


def test_a_two_rank_job_runs_its_ranks_in_its_allocation(cluster: Cluster, tmp_path: Path) -> None:
    sweep = tmp_path / "sweep"
    run_app("-m", "hydra/launcher=slurm", "mpi.ranks=2", *TINY, "epochs=2", "seed=3",
            f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=job", timeout=TIMEOUT_S)  # fmt: skip
    assert_complete_on_two_ranks(sweep / "job")
    (script,) = submission_scripts(sweep)
    # Two tasks in the allocation; one process in it, the job's front, which starts the ranks.
    assert "#SBATCH --ntasks-per-node=2" in script
    assert "--ntasks=1 --cpus-per-task=2" in script


def squeue(*fields: str) -> list[list[str]]:
    out = subprocess.run(["squeue", "--noheader", f"--format={'|'.join(fields)}"], capture_output=True, text=True)
    return [line.split("|") for line in out.stdout.splitlines() if line.strip()]


def wait_for(condition: Callable[[], bool], what: str | Callable[[], str], timeout: float = 300) -> None:
    """Poll ``condition``; ``what`` (or what it returns, at the time-out) names what was awaited."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what() if callable(what) else what}")
        time.sleep(0.2)


def epochs_done(run_dir: Path) -> int:
    progress = run_dir / "progress.csv"
    return len(progress.read_text().splitlines()) - 1 if progress.exists() else 0


def test_a_preempted_job_is_requeued_and_resumes_from_its_last_epoch(cluster: Cluster, tmp_path: Path) -> None:
    sweep, epochs = tmp_path / "sweep", 100
    run_dir = sweep / "job"
    app = subprocess.Popen(
        [sys.executable, "-m", "octosweep", "-m", "hydra/launcher=slurm", *TINY, f"epochs={epochs}",
         "evaluate=false", f"hydra.sweep.dir={sweep}", "hydra.sweep.subdir=job"],
        cwd=ROOT, env=app_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        wait_for(lambda: epochs_done(run_dir) >= 1, "the job's first epoch", TIMEOUT_S)
        ((job_id,),) = squeue("%i")
        # What SLURM sends (through submitit's --signal) before a preemption or the time
        # limit: submitit saves the job's submission and requeues it (scontrol requeue).
        subprocess.run(["scancel", "--signal=USR2", job_id], check=True)
        requeued = False

        seen: list[dict[str, str]] = []

        def running_again() -> bool:
            nonlocal requeued
            states = {state: reason for _, state, reason in squeue("%i", "%T", "%r")}
            seen.append(states)
            if "PENDING" in states:
                requeued = True
                # SLURM holds a requeued job back for minutes (its BeginTime); start it now.
                subprocess.run(["scontrol", "update", f"JobId={job_id}", "StartTime=now"], capture_output=True)
                subprocess.run(["scontrol", "release", job_id], capture_output=True)  # if it was held
            return app.poll() is not None or (requeued and "RUNNING" in states)

        wait_for(running_again, lambda: f"the requeued job to start again (squeue last saw {seen[-3:]})", TIMEOUT_S)
        output, _ = app.communicate(timeout=TIMEOUT_S)
    finally:
        if app.poll() is None:
            app.kill()
            app.wait()
    assert app.returncode == 0, output[-3000:]
    assert requeued
    log = (run_dir / "__main__.log").read_text()
    resumed = re.search(r"resuming \S+ after epoch (\d+)", log)
    assert resumed and 1 <= int(resumed.group(1)) < epochs, log[-2000:]
    assert pd.read_csv(run_dir / "progress.csv").epoch.tolist() == list(range(1, epochs + 1))
    assert json.loads((run_dir / "result.json").read_text())["status"] == "complete"


@pytest.mark.parametrize(
    ("override", "error"),
    [
        ("hydra.launcher.partition=nonexistent", "hydra.launcher.partition=nonexistent: no such partition"),
        ("+hydra.launcher.additional_parameters.no-such-option=1",
         "hydra.launcher: sbatch refused the jobs (sbatch: unrecognized option '--no-such-option=1')"),
    ],
)  # fmt: skip
def test_a_bad_slurm_setting_is_one_line_and_submits_nothing(
    cluster: Cluster, tmp_path: Path, override: str, error: str
) -> None:
    sweep, queued = tmp_path / "sweep", squeue("%i")
    proc = run_app("-m", "hydra/launcher=slurm", override, *FAST, f"hydra.sweep.dir={sweep}", check=False)
    assert proc.returncode != 0
    assert error in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    # Nothing submitted: no job id that was not queued before (an earlier test's job may have left since).
    assert {job for (job,) in squeue("%i")} <= {job for (job,) in queued}
    assert results(sweep) == {}


def test_slurm_local_has_the_basic_launchers_run_dirs(tmp_path: Path) -> None:
    """Runs everywhere: the launcher's logic on submitit's local executor."""
    assert_same_dirs_as_the_basic_launcher(tmp_path / "sweep", ["hydra/launcher=slurm_local"])


def test_tasks_per_node_is_refused_for_mpi_ranks(tmp_path: Path) -> None:
    proc = run_app("-m", "hydra/launcher=slurm_local", "hydra.launcher.tasks_per_node=2", *FAST,
                   f"hydra.sweep.dir={tmp_path}", check=False)  # fmt: skip
    assert proc.returncode != 0 and "Traceback" not in proc.stderr
    assert "hydra.launcher.tasks_per_node=2: leave it at 1; a job's tasks are its mpi.ranks" in proc.stderr
