"""The files a run directory holds besides its checkpoints, each defined once.

The training side writes them and ``analysis`` reads them back, both through the names
here; this module imports neither torch nor the training code, so that an analysis of
runs made elsewhere needs only pandas. ``docs/CONTRACTS.md`` describes the same files,
and a test checks it against these definitions.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any


@dataclass
class EpochRecord:
    """One row of ``progress.csv``: a finished epoch."""

    epoch: int
    env_steps: int  # summed over MPI ranks
    updates: int  # per rank: the ranks step together
    train_success: float
    test_success: float
    test_mean_return: float
    actor_loss: float
    critic_loss: float
    mean_q: float
    wall_s: float
    # CPU seconds, summed over ranks: the cost of the run alone, where wall seconds also
    # count whatever else the machine was doing.
    cpu_s: float
    # The goal curriculum (octosweep.config.CurriculumConfig): the epoch's training goal_scale
    # and its curriculum test's success (None, an empty cell, where it trained at 1: no test).
    goal_scale: float = 1.0
    curriculum_success: float | None = None


PROGRESS_COLUMNS = [f.name for f in fields(EpochRecord)]
# The columns whose missing value is None (an empty cell in the file), not NaN.
PROGRESS_OPTIONAL = [f.name for f in fields(EpochRecord) if f.default is None]

# The columns of ``episodes.parquet``, in order: one row per evaluation step.
EPISODE_COLUMNS = ("episode", "t", "x", "y", "z", "ax", "ay", "az", "goal_x", "goal_y", "goal_z",
                   "dg_x", "dg_y", "dg_z", "collision", "distance", "success")  # fmt: skip


@dataclass
class SolvedRecord:
    """``result.json``'s ``solved``: the definition of solved, the first epoch that met it and
    what the run had cost by then (costs summed over ranks; all null when never solved)."""

    threshold: float
    patience: int
    epoch: int | None
    updates: int | None
    env_steps: int | None
    wall_s: float | None
    cpu_s: float | None


@dataclass
class RunResult:
    """``result.json``: a finished run. A run directory without one is running, killed or failed."""

    status: str  # "complete" | "pruned"
    solved: SolvedRecord
    stopped_when_solved: bool  # stop.threshold ended it
    stop_reason: str  # "epochs", "solved", "max_cost", "beat_best" or "pruned"
    epochs: int
    final_test_success: float | None
    best_test_success: float | None
    objective: dict[str, Any]  # {name, value}
    wall_s: float
    env_steps: int  # summed over MPI ranks
    updates: int  # per rank
    seed: int
    ranks: int
    command: str  # the app and its overrides
    versions: dict[str, str]
    commit: str | None  # the code's git commit at the start ("-dirty": changed); null outside a checkout
    finished_at: str  # %Y-%m-%dT%H:%M:%S%z

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


RESULT_FIELDS = [f.name for f in fields(RunResult)]
SOLVED_FIELDS = [f.name for f in fields(SolvedRecord)]
