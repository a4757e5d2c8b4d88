"""When a run counts as solved, and the number a run hands to a sweeper (higher is better).

A run is *solved* at the first epoch that completes ``patience`` consecutive epochs of test
success at or above ``threshold``; what it cost until then (updates, env steps and CPU
seconds summed over ranks, wall seconds) is its time to solve.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Sequence

import numpy as np

from envs.options import names
from octosweep.config import CostUnit
from octosweep.run_files import EpochRecord, SolvedRecord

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


def solved_summary(records: Sequence[EpochRecord], threshold: float, patience: int) -> SolvedRecord:
    """``result.json``'s ``solved``: the definition, and the epoch and costs (null if never)."""
    solved = solved_at(records, threshold, patience)
    costs = asdict(solved) if solved else dict.fromkeys(f.name for f in fields(Solved))
    return SolvedRecord(threshold=threshold, patience=patience, **costs)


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


def projected_time_to_solve(
    records: Sequence[EpochRecord],
    threshold: float,
    patience: int,
    unit: str,
    unsolved_penalty: float,
    budget: float | None = None,
) -> float:
    """Minus the cost in ``unit`` until solved, where a run never solved scores by where its
    whole test-success curve points, so that a search learns from the runs that did not solve.

    Solved: its time to solve, as :func:`time_to_solve`. Unsolved, with budget ``B``
    (``budget``, or what it spent): ``-B x (1 + (unsolved_penalty - 1) x gap)``, between
    ``-B`` and ``-B x unsolved_penalty`` (below every run solved within the budget), with
    ``gap`` in [0, 1] made of

    - 0.9 x the cost still needed to reach ``threshold`` from the last value at the pace of
      the curve's second half (a least-squares slope of test success against cost), as a
      share of ``(unsolved_penalty - 1) x B`` (1 where the curve is not rising, or farther);
    - 0.1 x one minus the area under the curve over the budget (each epoch's value held
      from its end until the next, the last one until ``B``), normalised to [0, 1].

    So a run at 0.8 and rising ranks above one stuck at 0.8, which ranks above one stuck at
    0.3, and a run that never moved scores ``-B x unsolved_penalty``.
    """
    solved = solved_at(records, threshold, patience)
    if solved is not None:
        return -cost(solved, unit)
    costs = [cost(r, unit) for r in records]
    success = [r.test_success for r in records]
    horizon = max(costs[-1], float(budget)) if budget is not None else costs[-1]
    if horizon <= 0:
        return -0.0
    ends = [*costs[1:], horizon]
    area = sum(s * (end - start) for s, start, end in zip(success, costs, ends, strict=True)) / horizon
    room = (unsolved_penalty - 1) * horizon  # what the projection may add before it counts as never
    still_needed = 1.0
    tail_costs, tail_success = costs[len(costs) // 2 :], success[len(costs) // 2 :]
    if room > 0 and len(tail_costs) >= 2 and max(tail_costs) > min(tail_costs):
        slope = float(np.polyfit(tail_costs, tail_success, 1)[0])
        if slope > 0:
            still_needed = min(1.0, max(0.0, threshold - success[-1]) / slope / room)
    gap = 0.9 * still_needed + 0.1 * (1.0 - min(1.0, max(0.0, area)))
    return -horizon * (1.0 + (unsolved_penalty - 1.0) * gap)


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
    :func:`time_to_solve`; ``projected_time_to_solve``: see :func:`projected_time_to_solve`."""
    if not records:
        return float("nan")
    success = [r.test_success for r in records]
    if name == "last5_mean":
        return sum(success[-5:]) / len(success[-5:])
    if name == "auc":
        return sum(success) / len(success)
    if name == "time_to_solve":
        return time_to_solve(records, threshold, patience, unit, unsolved_penalty, budget)
    if name == "projected_time_to_solve":
        return projected_time_to_solve(records, threshold, patience, unit, unsolved_penalty, budget)
    raise ValueError(f"objective.name must be last5_mean, auc, time_to_solve or projected_time_to_solve, got {name!r}")
