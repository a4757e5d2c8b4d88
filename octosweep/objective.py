"""When a run counts as solved, and the number a run hands to a sweeper (higher is better).

A run is *solved* at the first epoch that completes ``patience`` consecutive epochs of test
success at or above ``threshold``; what it cost until then (updates, env steps and CPU
seconds summed over ranks, wall seconds) is its time to solve.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any, Sequence

from envs.options import names
from octosweep.config import CostUnit
from octosweep.rundir import EpochRecord

UNITS = names(CostUnit)


@dataclass
class Solved:
    """The epoch a run was solved at and what it had cost by then."""

    epoch: int
    updates: int
    env_steps: int
    wall_s: float
    cpu_s: float


def solved_at(records: Sequence[EpochRecord], threshold: float, patience: int = 1) -> Solved | None:
    """The first epoch that ends ``patience`` epochs in a row at test success >= ``threshold``."""
    streak = 0
    for record in records:
        streak = streak + 1 if record.test_success >= threshold else 0
        if streak >= patience:
            return Solved(record.epoch, record.updates, record.env_steps, record.wall_s, record.cpu_s)
    return None


def solved_summary(records: Sequence[EpochRecord], threshold: float, patience: int) -> dict[str, Any]:
    """``result.json``'s ``solved``: the definition, and the epoch and costs (null if never)."""
    solved = solved_at(records, threshold, patience)
    costs = asdict(solved) if solved else dict.fromkeys(f.name for f in fields(Solved))
    return {"threshold": threshold, "patience": patience, **costs}


def cost(record: EpochRecord | Solved, unit: str) -> float:
    """What the run had cost by the end of ``record``'s epoch, in ``unit``."""
    if unit not in UNITS:
        raise ValueError(f"objective.unit must be one of {UNITS}, got {unit!r}")
    return float(getattr(record, unit))


def time_to_solve(
    records: Sequence[EpochRecord],
    threshold: float,
    patience: int,
    unit: str,
    unsolved_penalty: float,
    budget: float | None = None,
) -> float:
    """Minus the cost in ``unit`` until solved. A run never solved spent its whole budget
    (``budget`` in ``unit`` where the run had one, ``stop.max_cost``; else what it ran), and
    scores minus that budget times ``unsolved_penalty - final test success``: below every
    solved run (for a penalty of 2 or more), and the closer it came, the higher."""
    solved = solved_at(records, threshold, patience)
    if solved is not None:
        return -cost(solved, unit)
    last = records[-1]
    spent = cost(last, unit) if budget is None else float(budget)
    return -spent * (unsolved_penalty - last.test_success)


def objective(
    records: Sequence[EpochRecord],
    name: str,
    *,
    threshold: float = 0.9,
    patience: int = 1,
    unit: str = "wall_s",
    unsolved_penalty: float = 2.0,
    budget: float | None = None,
) -> float:
    """``last5_mean``: mean test success over the last 5 epochs; ``auc``: mean test success
    over all epochs (area under the success curve per epoch); ``time_to_solve``: see
    :func:`time_to_solve`."""
    if not records:
        return float("nan")
    success = [r.test_success for r in records]
    if name == "last5_mean":
        return sum(success[-5:]) / len(success[-5:])
    if name == "auc":
        return sum(success) / len(success)
    if name == "time_to_solve":
        return time_to_solve(records, threshold, patience, unit, unsolved_penalty, budget)
    raise ValueError(f"objective.name must be last5_mean, auc or time_to_solve, got {name!r}")
