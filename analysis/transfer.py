"""The transfer matrix: how a trained policy flies maps it did not train on.

``python -m octosweep.evaluate run_dir=RUN task=NAME`` writes ``RUN/transfer/<task name>/``
(episodes.parquet and evaluation.json, like a run's own evaluation). Each run's own
evaluation (its training task) and its transfers are read back here; a cell of the matrix is
one training task and variant (a row) on one target (a column), and holds, over the seeds
(runs) that have it: the success rate, SPL against the A* planner on the target map
(analysis.planner) and the collisions per episode, each as the IQM over seeds with its
bootstrap 95 % CI.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from analysis.load import AnalysisError
from analysis.planner import PlannerLookup, episode_summary, spl_terms
from analysis.stats import stratified_bootstrap_iqm

TRANSFER_DIR = "transfer"  # octosweep.evaluate's folder of a run's zero-shot evaluations
METRICS = ("success", "spl", "collisions")


@dataclass
class Evaluation:
    """One run's evaluation episodes on one target, and the folder whose evaluation.json
    says which env they ran in."""

    run: str
    target: str
    directory: Path
    episodes: pd.DataFrame


def evaluations(runs: pd.DataFrame, own_episodes: pd.DataFrame) -> list[Evaluation]:
    """Every run's own evaluation (the target is its training task) and its transfers."""
    own = dict(tuple(own_episodes.groupby("run")))
    found = []
    for run in runs.itertuples():
        if run.run in own:
            found.append(Evaluation(run.run, str(run.task), Path(run.path), own[run.run]))
        for parquet in sorted((Path(run.path) / TRANSFER_DIR).glob("*/episodes.parquet")):
            found.append(Evaluation(run.run, parquet.parent.name, parquet.parent, pd.read_parquet(parquet)))
    return found


def per_seed(found: list[Evaluation], planner_of: PlannerLookup) -> pd.DataFrame:
    """One row per run and target: episodes, success rate, SPL and collisions per episode;
    SPL is NaN (and the problem listed in ``attrs["problems"]``) where the target's env
    cannot be made again."""
    rows, problems = [], []
    for ev in found:
        summary = episode_summary(ev.episodes.assign(run=ev.run))
        collisions = ev.episodes.groupby("episode")["collision"].sum()
        try:
            planner, threshold = planner_of(ev.directory)
            lengths = np.array(
                [planner.path_length(s, g) for s, g in zip(summary["start"], summary["goal"], strict=True)]
            )
            spl = float(spl_terms(summary, lengths, threshold)["spl_term"].mean())
        except AnalysisError as exc:
            problems.append(f"{ev.run} on {ev.target}: {exc}")
            spl = float("nan")
        rows.append(
            {
                "run": ev.run,
                "target": ev.target,
                "episodes": len(summary),
                "success": float(summary["success"].mean()),
                "spl": spl,
                "collisions": float(collisions.mean()),
            }
        )
    frame = pd.DataFrame(rows, columns=["run", "target", "episodes", *METRICS])
    frame.attrs["problems"] = problems
    return frame


def transfer_table(seeds: pd.DataFrame, runs: pd.DataFrame, n_boot: int = 2000) -> pd.DataFrame:
    """Per training task, variant and target: the seeds and episodes behind the cell, and each
    metric's IQM over seeds with its bootstrap 95 % CI (``<metric>``, ``_low``, ``_high``)."""
    frame = seeds.merge(runs[["run", "task", "variant"]], on="run")
    rows = []
    for (task, variant, target), cell in frame.groupby(["task", "variant", "target"], sort=True):
        row = {"task": task, "variant": variant, "target": target}
        row |= {"seeds": len(cell), "episodes": int(cell["episodes"].sum())}
        for metric in METRICS:
            values = cell[metric].dropna().to_numpy(float)
            point, low, high = stratified_bootstrap_iqm([values], n_boot=n_boot) if values.size else (np.nan,) * 3
            row |= {metric: point, f"{metric}_low": low, f"{metric}_high": high}
        rows.append(row)
    columns = ["task", "variant", "target", "seeds", "episodes"]
    return pd.DataFrame(rows, columns=[*columns, *(f"{m}{s}" for m in METRICS for s in ("", "_low", "_high"))])


def transfer_matrix(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` as the matrix a reader scans: a row per training task / variant, a column
    per target, each cell "success % [CI] · SPL [CI] · collisions per episode [CI] (seeds)"."""
    if table.empty:
        return pd.DataFrame()

    def cell(row: pd.Series) -> str:
        return (
            f"{_with_ci(row, 'success', 100, '.0f')} % · SPL {_with_ci(row, 'spl', 1, '.2f')} · "
            f"{_with_ci(row, 'collisions', 1, '.3g')} coll./ep. ({row['seeds']} seeds)"
        )

    cells = table.assign(trained_on=table["task"] + " / " + table["variant"], cell=table.apply(cell, axis=1))
    matrix = cells.pivot(index="trained_on", columns="target", values="cell").fillna("")
    return matrix.reset_index().rename_axis(columns=None)


def _with_ci(row: pd.Series, metric: str, scale: float, fmt: str) -> str:
    """``row``'s ``metric`` and its CI, times ``scale``, as "value [low, high]"; "n/a" if NaN."""
    if np.isnan(row[metric]):
        return "n/a"
    value, low, high = (row[f"{metric}{end}"] * scale for end in ("", "_low", "_high"))
    return f"{value:{fmt}} [{low:{fmt}}, {high:{fmt}}]"
