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

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from analysis.env import eval_env_spec, make_eval_env
from analysis.load import AnalysisError
from analysis.planner import VoxelPlanner, episode_summary, spl_terms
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
    found = []
    for run in runs.itertuples():
        own = own_episodes[own_episodes["run"] == run.run] if len(own_episodes) else own_episodes
        if len(own):
            found.append(Evaluation(run.run, str(run.task), Path(run.path), own))
        for parquet in sorted((Path(run.path) / TRANSFER_DIR).glob("*/episodes.parquet")):
            found.append(Evaluation(run.run, parquet.parent.name, parquet.parent, pd.read_parquet(parquet)))
    return found


def planner_lookup() -> Callable[[Path], tuple[VoxelPlanner, float]]:
    """A function from an evaluation's folder to the planner of its env's map and the env's
    distance threshold, one planner per distinct env (a map's graph is built once)."""
    cache: dict[str, tuple[VoxelPlanner, float]] = {}

    def lookup(directory: Path) -> tuple[VoxelPlanner, float]:
        key = json.dumps(eval_env_spec(directory), sort_keys=True)
        if key not in cache:
            world = make_eval_env(directory).unwrapped
            cache[key] = (VoxelPlanner(world), float(world.distance_threshold))
        return cache[key]

    return lookup


def per_seed(found: list[Evaluation], planner_of: Callable[[Path], tuple[VoxelPlanner, float]]) -> pd.DataFrame:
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
        row: dict = {"task": task, "variant": variant, "target": target, "seeds": len(cell)}
        row["episodes"] = int(cell["episodes"].sum())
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

    def cell(row: pd.Series) -> str:
        def shown(metric: str, scale: float, fmt: str) -> str:
            if np.isnan(row[metric]):
                return "n/a"
            low, high = row[f"{metric}_low"] * scale, row[f"{metric}_high"] * scale
            return f"{row[metric] * scale:{fmt}} [{low:{fmt}}, {high:{fmt}}]"

        return (
            f"{shown('success', 100, '.0f')} % · SPL {shown('spl', 1, '.2f')} · "
            f"{shown('collisions', 1, '.3g')} coll./ep. ({row['seeds']} seeds)"
        )

    if table.empty:
        return pd.DataFrame()
    cells = table.assign(trained_on=table["task"] + " / " + table["variant"], cell=table.apply(cell, axis=1))
    matrix = cells.pivot(index="trained_on", columns="target", values="cell").fillna("")
    return matrix.reset_index().rename_axis(columns=None)
