"""Success curves as in the thesis's figure 4.2 (docs/environments.md, Metrics).

Each run's test success is first smoothed with a *trailing* moving average over
``window`` epochs (epoch e averages epochs e-window+1..e, fewer at the start), then the
median and the quartiles are taken over the runs (seeds) of a variant at each epoch. This
order (smooth each seed, then aggregate) is what the plot script of OpenAI baselines' HER,
which the thesis used, does; trailing rather than centred so a point never uses later epochs.
"""

from __future__ import annotations

import pandas as pd
from matplotlib.ticker import MaxNLocator

from analysis.figures import Figure, plt
from analysis.stats import median_iqr

SMOOTHING_WINDOW = 5


def smooth(values: pd.Series, window: int = SMOOTHING_WINDOW) -> pd.Series:
    """Trailing moving average over ``window`` points (shorter at the start)."""
    return values.rolling(window, min_periods=1).mean()


def success_curves(progress: pd.DataFrame, runs: pd.DataFrame, window: int = SMOOTHING_WINDOW) -> pd.DataFrame:
    """Tidy curve data: task, variant, epoch, median, q25, q75, n (runs at that epoch).

    ``runs`` must carry ``run``, ``task`` and ``variant`` (see load.assign_variants).
    """
    frame = progress[["run", "epoch", "test_success"]].merge(runs[["run", "task", "variant"]], on="run")
    frame = frame.sort_values(["run", "epoch"])
    frame["smoothed"] = frame.groupby("run")["test_success"].transform(lambda s: smooth(s, window))
    grouped = frame.groupby(["task", "variant", "epoch"])["smoothed"]
    return median_iqr(grouped)


def plot_success_curves(curves: pd.DataFrame, window: int = SMOOTHING_WINDOW, ncols: int | None = None) -> Figure:
    """One panel per task (``ncols`` to a row, default all in one), a median line and IQR
    band per variant. Returns the figure (line i of a panel is variant i in sorted order, so
    tests can read the data back)."""
    tasks = sorted(curves["task"].unique())
    ncols = max(1, min(ncols or len(tasks), len(tasks)))
    nrows = max(1, -(-len(tasks) // ncols))
    fig, axes = plt.subplots(nrows, ncols, figsize=(5 * ncols, 3.8 * nrows), squeeze=False)
    for ax in axes.flat[len(tasks) :]:
        ax.set_visible(False)
    for ax, task in zip(axes.flat[: len(tasks)], tasks, strict=True):
        for variant, data in curves[curves["task"] == task].groupby("variant", sort=True):
            (line,) = ax.plot(data["epoch"], data["median"], label=variant)
            ax.fill_between(data["epoch"], data["q25"], data["q75"], color=line.get_color(), alpha=0.25, linewidth=0)
        ax.set(title=task, xlabel="epoch", ylabel="test success rate", ylim=(-0.02, 1.02))
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small")
    fig.suptitle(f"median over seeds, IQR shaded, trailing mean over {window} epochs", fontsize="medium")
    fig.tight_layout()
    return fig
