"""How an Optuna trial's members (its seeds x variants, ``hydra.sweeper.seeds_per_trial`` and
``variants``) combine into the trial's one value: its objective over the members, and its
value at each epoch that the pruner judges (``hydra.sweeper.aggregate``: median, mean, min,
iqm). Torch-free: the sweeper plugin imports it, and so do the app's trial reporter
(octosweep/trial.py) and analysis/ (for the IQM). Not to be confused with
analysis/aggregates.py, the report's aggregates over tasks and runs (Agarwal et al. 2021)."""

from __future__ import annotations

from typing import Callable, Sequence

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


def aggregate(how: str, values: Sequence[float]) -> float:
    """``values`` combined as ``how`` says: median, mean, min or iqm."""
    if how not in AGGREGATES:
        raise ValueError(f"hydra.sweeper.aggregate must be one of {tuple(AGGREGATES)}, got {how!r}")
    return AGGREGATES[how](values)
