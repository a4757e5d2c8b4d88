"""Several sweeps in one report: every sweep directory named on the command line is a
configuration to compare (``python -m analysis.report SWEEP_A SWEEP_B``, ``make compare``).

The variants of a report come from the config keys that differ between runs
(load.assign_variants). Two sweeps of the same grid (say, the same four reward x
observation variants before and after a code change) would then share labels, and their
runs would be pooled into one line; so where a label occurs in more than one sweep, every
label gets its sweep's name in front.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import pandas as pd

from analysis.load import assign_variants


def sweep_names(roots: Sequence[Path]) -> list[str]:
    """A short name per root: its directory name, or its whole path where names repeat
    (two sweeps both called multirun/quick on different machines' copies)."""
    names = [r.resolve().name or str(r) for r in roots]
    return [str(r) if names.count(n) > 1 else n for r, n in zip(roots, names, strict=True)]


def label_sweeps(runs: pd.DataFrame, roots: Sequence[Path]) -> pd.DataFrame:
    """runs with a ``sweep`` column: the name of the innermost root that holds the run's path."""
    resolved = [(Path(r).resolve(), n) for r, n in zip(roots, sweep_names(roots), strict=True)]

    def sweep_of(path: str) -> str:
        p = Path(path).resolve()
        holders = [(len(r.parts), n) for r, n in resolved if p == r or p.is_relative_to(r)]
        return max(holders)[1] if holders else ""

    return runs.assign(sweep=runs["path"].map(sweep_of))


def compare_variants(
    runs: pd.DataFrame, roots: Sequence[Path], by: Sequence[str] | None = None, config_keys: Sequence[str] = ()
) -> pd.DataFrame:
    """runs with ``sweep`` and ``variant``; with several roots whose runs would share a
    variant label, the label becomes 'sweep / variant' (just the sweep where no key differs)."""
    labelled = assign_variants(label_sweeps(runs, roots), by, config_keys)
    if labelled["sweep"].nunique() < 2:
        return labelled
    shared = labelled.groupby("variant")["sweep"].nunique() > 1
    if not shared.any():
        return labelled
    keyless = labelled["variant"] == "all"
    return labelled.assign(variant=labelled["sweep"].where(keyless, labelled["sweep"] + " / " + labelled["variant"]))
