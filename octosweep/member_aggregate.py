"""How an Optuna trial's members (its seeds x variants, ``hydra.sweeper.seeds_per_trial`` and
``variants``) combine into the trial's one value: its objective over the members, and its
value at each epoch that the pruner judges (``hydra.sweeper.aggregate``: median, mean, min,
iqm; with ``variant_aggregate``, each variant's members first, then the variants).
Torch-free: the sweeper plugin imports it, and so do the app's trial reporter
(octosweep/trial.py) and analysis/ (for the IQM). Not to be confused with
analysis/aggregates.py, the report's aggregates over tasks and runs (Agarwal et al. 2021)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional, Sequence

import numpy as np


def interquartile_mean(x: np.ndarray | Sequence[float], axis: int = -1) -> np.ndarray:
    """The mean of the middle 50 % along ``axis``: int(0.25 n) values cut at each end, the
    IQM of Agarwal et al. 2021. The same steps as ``scipy.stats.trim_mean(x, 0.25, axis)``
    (so the same values), without importing scipy.stats, which takes half a second."""
    a = np.asarray(x, dtype=float)
    n = a.shape[axis]
    cut = int(0.25 * n)
    middle = np.partition(a, (cut, n - cut - 1), axis=axis)
    keep = [slice(None)] * a.ndim
    keep[axis] = slice(cut, n - cut)  # a view, as scipy takes: a copy would sum in another order
    return np.mean(middle[tuple(keep)], axis=axis)


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean of ``values``: the mean of the middle 50 % (:func:`interquartile_mean`)."""
    return float(interquartile_mean(values))


AGGREGATES: dict[str, Callable[[Sequence[float]], float]] = {
    "median": lambda v: float(np.median(v)),
    "mean": lambda v: float(np.mean(v)),
    "min": lambda v: float(np.min(v)),
    "iqm": iqm,
}


def aggregate(how: str, values: Sequence[float], key: str = "hydra.sweeper.aggregate") -> float:
    """``values`` combined as ``how`` says: median, mean, min or iqm."""
    if how not in AGGREGATES:
        raise ValueError(f"{key} must be one of {tuple(AGGREGATES)}, got {how!r}")
    return AGGREGATES[how](values)


@dataclass(frozen=True)
class TrialAggregate:
    """How a trial's members' values (its objective, or its test success at a pruner step)
    make the trial's one value: ``how`` over all of them, or, with ``across``, ``how`` over
    each variant's members and then ``across`` over the variants (``variants[i]`` is member
    i's). ``across="min"`` makes a trial as good as its worst variant: with tasks as the
    variants, a trial that solves the easy task at once and the hard one never ranks below
    one that solves both, as a target of "every task solved" asks."""

    how: str = "median"
    across: Optional[str] = None
    variants: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        aggregate(self.how, [0.0])  # a bad name fails here, before any trial runs
        if self.across is not None:
            aggregate(self.across, [0.0], "hydra.sweeper.variant_aggregate")

    def __call__(self, values: Sequence[float]) -> float:
        if self.across is None or not self.variants:
            return aggregate(self.how, values)
        groups: dict[str, list[float]] = {}
        for variant, value in zip(self.variants, values, strict=True):
            groups.setdefault(variant, []).append(float(value))
        return aggregate(self.across, [aggregate(self.how, group) for group in groups.values()])

    def __str__(self) -> str:
        return self.how if self.across is None else f"{self.across} over variants of the {self.how}"
