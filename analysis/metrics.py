"""The thesis's four per-time-step metrics of evaluation episodes (docs/environments.md, Metrics; thesis 4.2.1).

For step t of an episode, with p the position before the step, g the true goal, a the
attempted offset (action * max_step_size) and m the max step size:
- distance: distance to the goal after the step (the env's ``info["distance"]``);
- cosine: cos(a, g - p), NaN when either vector is zero (no direction to compare);
- magnitude: |a| / |clip(g - p, -m, m)| (clipped per axis: the action space is a box),
  1 = the optimal step in free space;
- collisions: collisions so far in the episode, this step included.
Aggregates are median and quartiles over the episodes still running at step t (episodes
end early on success), reported with that count n.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from matplotlib.ticker import MaxNLocator

from analysis.figures import Figure, plt
from analysis.stats import median_iqr

METRICS = ("distance", "cosine", "magnitude", "collisions")
LABELS = {
    "distance": "distance to goal [m]",
    "cosine": "cos(action, goal direction)",
    "magnitude": "|action| / |clipped goal offset|",
    "collisions": "cumulative collisions",
}


def step_metrics(episodes: pd.DataFrame, max_step_size: pd.Series | float) -> pd.DataFrame:
    """episodes (run, episode, t, ...) -> the same rows with the four METRICS columns.

    max_step_size: one number, or a Series indexed by run (e.g. runs' eval.max_step_size).
    """
    frame = episodes.sort_values(["run", "episode", "t"]).reset_index(drop=True)
    if isinstance(max_step_size, pd.Series):
        m = frame["run"].map(max_step_size).to_numpy(dtype=float)[:, None]
    else:
        m = np.full((len(frame), 1), float(max_step_size))
    action = frame[["ax", "ay", "az"]].to_numpy(dtype=float)
    offset = frame[["goal_x", "goal_y", "goal_z"]].to_numpy(dtype=float) - frame[["x", "y", "z"]].to_numpy(dtype=float)
    a_norm = np.linalg.norm(action, axis=1)
    o_norm = np.linalg.norm(offset, axis=1)
    clipped_norm = np.linalg.norm(np.clip(offset, -m, m), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cosine = np.einsum("ij,ij->i", action, offset) / (a_norm * o_norm)
        magnitude = a_norm / clipped_norm
    cosine[(a_norm == 0) | (o_norm == 0)] = np.nan
    magnitude[clipped_norm == 0] = np.nan
    return frame.assign(
        cosine=cosine,
        magnitude=magnitude,
        collisions=frame.groupby(["run", "episode"])["collision"].cumsum().astype(int),
    )


def aggregate_metrics(steps: pd.DataFrame, by: str = "variant") -> pd.DataFrame:
    """Median and quartiles per ``by`` value and time step over episodes (of all runs of
    that value): columns by, t, metric, median, q25, q75, n."""
    long = steps.melt(id_vars=[by, "t"], value_vars=list(METRICS), var_name="metric")
    grouped = long.groupby([by, "metric", "t"])["value"]
    return median_iqr(grouped)


def plot_step_metrics(agg: pd.DataFrame, title: str, by: str = "variant") -> Figure:
    """Four panels (METRICS order), a median line with IQR band per ``by`` value (sorted)."""
    fig, axes = plt.subplots(1, len(METRICS), figsize=(4.2 * len(METRICS), 3.4), squeeze=False)
    for ax, metric in zip(axes[0], METRICS, strict=True):
        for key, data in agg[agg["metric"] == metric].groupby(by, sort=True):
            (line,) = ax.plot(data["t"], data["median"], label=str(key), marker=".")
            ax.fill_between(data["t"], data["q25"], data["q75"], color=line.get_color(), alpha=0.25, linewidth=0)
        ax.set(title=LABELS[metric], xlabel="time step")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize="small")
    fig.suptitle(f"{title}: median over evaluation episodes, IQR shaded", fontsize="medium")
    fig.tight_layout()
    return fig
