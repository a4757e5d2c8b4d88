"""The data preparation that the HTML report (analysis.report) and the results page
(analysis.results) share: evaluation steps with their metrics, a run's first evaluation
episode, and what a run's task is (its episode length, from the task's registration)."""

from __future__ import annotations

from typing import Sequence

import pandas as pd

from analysis.env import registered_episode_steps
from analysis.metrics import step_metrics

# Tasks whose episodes are at most this long (RandomDirection's 2 steps) have no per-step
# story to plot: their success tells it all.
SHORT_EPISODE_STEPS = 10


def max_step_sizes(runs: pd.DataFrame) -> pd.Series:
    """Each run's evaluation max step size (evaluation.json), indexed by run."""
    return runs.set_index("run")["eval.max_step_size"].astype(float)


def evaluation_steps(runs: pd.DataFrame, episodes: pd.DataFrame, columns: Sequence[str]) -> pd.DataFrame:
    """The evaluation steps of ``runs`` with the four step metrics and the runs' ``columns``
    (e.g. task, cell, variant), in the order of ``runs`` (then episode and step)."""
    mine = episodes[episodes["run"].isin(runs["run"])]
    if mine.empty:  # no run was evaluated (evaluate=false): no steps
        return runs[["run", *columns]].iloc[:0]
    return runs[["run", *columns]].merge(step_metrics(mine, max_step_sizes(runs)), on="run")


def first_episode(episodes: pd.DataFrame, run: str) -> pd.DataFrame:
    """The steps of ``run``'s first evaluation episode (the lowest number), which the
    trajectory plots show."""
    mine = episodes[episodes["run"] == run]
    return mine[mine["episode"] == mine["episode"].min()]


def episode_steps(runs: pd.DataFrame) -> pd.Series:
    """Each run's task's episode length: its registration's max_episode_steps, else (an id the
    envs package does not know) the run's own ``task.max_episode_steps``; NaN if neither."""
    registered = pd.to_numeric(
        runs["task_id"].map(lambda task_id: registered_episode_steps(str(task_id)) if pd.notna(task_id) else None),
        errors="coerce",
    )
    if "task.max_episode_steps" in runs:
        registered = registered.fillna(pd.to_numeric(runs["task.max_episode_steps"], errors="coerce"))
    return registered.astype(float)


def short_episodes(runs: pd.DataFrame) -> pd.Series:
    """Whether each run's task has short episodes (at most SHORT_EPISODE_STEPS steps)."""
    return episode_steps(runs) <= SHORT_EPISODE_STEPS
