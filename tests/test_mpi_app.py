"""The real training app on 2 real MPI ranks, end to end, as the README runs it.

tests/test_mpi_run.py covers the relaunch and its faults on a toy app; these check that the
real app's ranks agree on the end of the job (rank 0 evaluates and writes ``result.json``
while the other ranks wait), alone and through ``hydra/launcher=mpi``.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import yaml
from conftest import TINY, run_app

EPOCHS = 2
# TINY's RandomDirection: 2 cycles x 2 rollouts of T = 2 steps per epoch and rank.
STEPS_PER_RANK = EPOCHS * 2 * 2 * 2


def assert_complete_on_two_ranks(run_dir: Path) -> None:
    result = json.loads((run_dir / "result.json").read_text())
    assert result["status"] == "complete"
    assert result["ranks"] == 2
    assert result["env_steps"] == 2 * STEPS_PER_RANK  # summed over the ranks
    progress = pd.read_csv(run_dir / "progress.csv")
    assert progress.epoch.tolist() == list(range(1, EPOCHS + 1))
    assert progress.env_steps.tolist() == [2 * STEPS_PER_RANK // EPOCHS * e for e in range(1, EPOCHS + 1)]
    episodes = pd.read_parquet(run_dir / "episodes.parquet")
    assert episodes.episode.nunique() == 3  # TINY's task.eval_episodes
    assert (run_dir / "checkpoints" / "last.pt").exists()


def test_single_run_on_two_ranks(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = run_app("mpi.ranks=2", *TINY, f"epochs={EPOCHS}", f"hydra.run.dir={run_dir}")
    assert_complete_on_two_ranks(run_dir)
    assert "rank 1 failed" not in proc.stderr


def test_a_bad_checkpoint_on_two_ranks_is_one_line_naming_it(tmp_path: Path) -> None:
    """As on one rank (tests/test_checkpoint.py): the rank that reads the bad file reports it
    in the app's one line, which the front reports as its own, not as a RuntimeError."""
    run_dir = tmp_path / "run"
    run = ("mpi.ranks=2", *TINY, "protocol.n_cycles=1", "epochs=1", "evaluate=false", f"hydra.run.dir={run_dir}")
    run_app(*run)
    (run_dir / "result.json").unlink()  # as if killed after its last checkpoint: a start resumes it
    (rank1,) = (run_dir / "checkpoints").glob("rank1.*.pt")
    for bad in (rank1, run_dir / "checkpoints" / "last.pt"):  # read by rank 1 alone; by rank 0 first
        whole = bad.read_bytes()
        bad.write_bytes(whole[: len(whole) // 2])
        proc = run_app(*run, check=False)
        assert proc.returncode == 2, proc.stderr
        (line,) = proc.stderr.strip().splitlines()  # the ranks' own lines and MPICH's abort notices held back
        # Both ranks read last.pt (rank 1 for its point only), and either may be the first to tell.
        assert line.startswith(f"octosweep: error: {bad}: "), line
        bad.write_bytes(whole)


def test_multirun_through_the_mpi_launcher_on_two_ranks(tmp_path: Path) -> None:
    sweep_dir = tmp_path / "sweep"
    run_app(
        "-m",
        "hydra/launcher=mpi",
        "hydra.launcher.ranks=2",
        *TINY,
        f"epochs={EPOCHS}",
        "seed=3",
        f"hydra.sweep.dir={sweep_dir}",
        "hydra.sweep.subdir=job",
    )
    run_dir = sweep_dir / "job"
    assert_complete_on_two_ranks(run_dir)
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["mpi"]["ranks"] == 2
