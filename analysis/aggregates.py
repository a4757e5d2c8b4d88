"""Aggregate performance across tasks and runs, with stratified bootstrap confidence
intervals, as Agarwal et al. 2021 define them ("Deep Reinforcement Learning at the Edge of
the Statistical Precipice", NeurIPS; section numbers of the paper):

- stratified bootstrap CI (sec. 4.1): resample the runs of every task with replacement,
  each task its own size, independently; the CI is the percentile interval of the
  statistic over the resamples;
- performance profile / run-score distribution (sec. 4.2): F(tau) = 1/M sum_m 1/N_m
  sum_n 1[x_mn > tau], the fraction of runs scoring above tau, tasks weighed equally;
- aggregate metrics (sec. 4.3): median, interquartile mean (IQM: the mean of the middle
  50 % of all runs' scores, 25 % trimmed at each end), mean, and the optimality gap
  mean(max(0, gamma - x)) with gamma = 1;
- average probability of improvement (sec. 4.3): P(X > Y) = 1/M sum_m P(X_m > Y_m) with
  P(X_m > Y_m) = 1/(N K) sum_i sum_j S(x_mi, y_mj), S = 1 if x > y, 1/2 if x = y, else 0
  (the Mann-Whitney U statistic divided by N K);
- sample-efficiency curves (sec. 5): the IQM over all runs of the score at each point of
  training, with its stratified bootstrap CI band.

A score here is a run's test success, already in [0, 1] (1 = the best possible), so no
normalisation is needed. Tasks may have different numbers of runs: the pooled metrics
(median, IQM, mean, gap) weigh every run equally, as the paper's pooled N x M runs do; the
profile and P(X > Y) follow the paper's per-task averages, so there every task weighs equally.
"""

from __future__ import annotations

from itertools import combinations
from typing import Callable, Sequence

import numpy as np
import pandas as pd

from analysis.figures import Figure, plt
from octosweep.member_aggregate import interquartile_mean

Metric = Callable[[np.ndarray], np.ndarray]


def median_of(x: np.ndarray) -> np.ndarray:
    """Median over the last axis (one value per bootstrap replicate)."""
    return np.median(x, axis=-1)


def iqm_of(x: np.ndarray) -> np.ndarray:
    """Interquartile mean over the last axis: int(0.25 n) values cut at each end, as the
    paper's reference code does with scipy's trim_mean (:func:`interquartile_mean`)."""
    return interquartile_mean(x, axis=-1)


def mean_of(x: np.ndarray) -> np.ndarray:
    """Mean over the last axis."""
    return np.mean(x, axis=-1)


def optimality_gap(x: np.ndarray, gamma: float = 1.0) -> np.ndarray:
    """How far the scores fall short of ``gamma``, over the last axis: mean(max(0, gamma - x));
    scores above gamma earn nothing (sec. 4.3). Lower is better."""
    return np.mean(np.maximum(0.0, gamma - np.asarray(x, dtype=float)), axis=-1)


# The four aggregates of sec. 4.3, in the order the report shows them.
METRICS: dict[str, Metric] = {"median": median_of, "IQM": iqm_of, "mean": mean_of, "optimality gap": optimality_gap}


def bootstrap_strata(strata: Sequence[np.ndarray], n_boot: int, rng: np.random.Generator) -> list[np.ndarray]:
    """``n_boot`` stratified resamples: per stratum an (n_boot, its size) array whose row b is
    that stratum resampled with replacement for replicate b (sec. 4.1)."""
    return [a[rng.integers(0, a.size, size=(n_boot, a.size))] for a in strata]


def percentile_interval(replicates: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The percentile CI of bootstrap replicates (axis 0 = replicate): (low, high)."""
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(replicates, [alpha, 1.0 - alpha], axis=0)
    return low, high


def _arrays(strata: Sequence[Sequence[float]]) -> list[np.ndarray]:
    arrays = [np.asarray(s, dtype=float) for s in strata]
    if not arrays or any(a.size == 0 for a in arrays):
        raise ValueError("every stratum needs at least one score")
    return arrays


def aggregate_ci(
    strata: Sequence[Sequence[float]], metric: Metric, n_boot: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """``metric`` of all strata (tasks) pooled, and its stratified bootstrap percentile CI:
    (point, low, high)."""
    arrays = _arrays(strata)
    point = float(metric(np.concatenate(arrays)))
    replicates = metric(np.concatenate(bootstrap_strata(arrays, n_boot, np.random.default_rng(seed)), axis=1))
    low, high = percentile_interval(replicates, confidence)
    return point, float(low), float(high)


def performance_profile(strata: Sequence[Sequence[float]], taus: Sequence[float]) -> np.ndarray:
    """F(tau) per tau: the fraction of each task's runs scoring strictly above tau, averaged
    over tasks (sec. 4.2, run-score distribution)."""
    t = np.asarray(taus, dtype=float)
    return np.mean([(a[:, None] > t).mean(axis=0) for a in _arrays(strata)], axis=0)


def performance_profile_ci(
    strata: Sequence[Sequence[float]],
    taus: Sequence[float],
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The profile at ``taus`` and its pointwise stratified bootstrap CI band: (F, low, high)."""
    arrays = _arrays(strata)
    t = np.asarray(taus, dtype=float)
    resamples = bootstrap_strata(arrays, n_boot, np.random.default_rng(seed))
    # (n_boot, n_tau) per task, averaged over tasks.
    replicates = np.mean([(r[:, :, None] > t).mean(axis=1) for r in resamples], axis=0)
    low, high = percentile_interval(replicates, confidence)
    return performance_profile(arrays, t), low, high


def _pairwise_win(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) of one task over the last two axes of x[..., i, None] vs y[..., None, j]:
    the Mann-Whitney U statistic / (N K), a tie counting 1/2."""
    greater = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    ties = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return greater + 0.5 * ties


def probability_of_improvement(x_strata: Sequence[Sequence[float]], y_strata: Sequence[Sequence[float]]) -> float:
    """Average probability of improvement P(X > Y) = 1/M sum_m P(X_m > Y_m), strata paired by
    task (sec. 4.3): the chance that a run of X on a task, chosen at random, beats one of Y."""
    xs, ys = _arrays(x_strata), _arrays(y_strata)
    if len(xs) != len(ys):
        raise ValueError("X and Y need the same tasks")
    return float(np.mean([_pairwise_win(x, y) for x, y in zip(xs, ys, strict=True)]))


def probability_of_improvement_ci(
    x_strata: Sequence[Sequence[float]],
    y_strata: Sequence[Sequence[float]],
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> tuple[float, float, float]:
    """P(X > Y) and its stratified bootstrap CI: X's and Y's runs are resampled within each
    task, independently of each other. Returns (point, low, high)."""
    xs, ys = _arrays(x_strata), _arrays(y_strata)
    point = probability_of_improvement(xs, ys)
    rng = np.random.default_rng(seed)
    rx, ry = bootstrap_strata(xs, n_boot, rng), bootstrap_strata(ys, n_boot, rng)
    replicates = np.mean([_pairwise_win(x, y) for x, y in zip(rx, ry, strict=True)], axis=0)
    low, high = percentile_interval(replicates, confidence)
    return point, float(low), float(high)


def _strata(scores: pd.DataFrame, variant: str, tasks: Sequence[str] | None = None) -> list[np.ndarray]:
    """The scores of ``variant``, one array per task (sorted, or those of ``tasks``)."""
    own = scores[scores["variant"] == variant]
    by_task = {t: g["score"].to_numpy(dtype=float) for t, g in own.groupby("task", sort=True)}
    return [by_task[t] for t in (tasks if tasks is not None else sorted(by_task))]


def aggregate_table(scores: pd.DataFrame, n_boot: int = 2000, confidence: float = 0.95, seed: int = 0) -> pd.DataFrame:
    """One row per variant and metric of METRICS: value, low, high (stratified bootstrap CI),
    tasks and runs. ``scores``: one row per run with task, variant and score."""
    rows = []
    for variant in sorted(scores["variant"].unique()):
        strata = _strata(scores, variant)
        for name, metric in METRICS.items():
            point, low, high = aggregate_ci(strata, metric, n_boot, confidence, seed)
            rows.append(
                {
                    "variant": variant,
                    "metric": name,
                    "value": point,
                    "low": low,
                    "high": high,
                    "tasks": len(strata),
                    "runs": sum(s.size for s in strata),
                }
            )
    return pd.DataFrame(rows, columns=["variant", "metric", "value", "low", "high", "tasks", "runs"])


def profile_table(
    scores: pd.DataFrame,
    taus: Sequence[float] | None = None,
    n_boot: int = 2000,
    confidence: float = 0.95,
    seed: int = 0,
) -> pd.DataFrame:
    """The performance profile of every variant: rows variant, tau, fraction, low, high
    (default taus: 0 to 1 in steps of 0.02)."""
    t = np.linspace(0.0, 1.0, 51) if taus is None else np.asarray(taus, dtype=float)
    frames = []
    for variant in sorted(scores["variant"].unique()):
        fraction, low, high = performance_profile_ci(_strata(scores, variant), t, n_boot, confidence, seed)
        frames.append(pd.DataFrame({"variant": variant, "tau": t, "fraction": fraction, "low": low, "high": high}))
    return pd.concat(frames, ignore_index=True)


def improvement_table(
    scores: pd.DataFrame, n_boot: int = 2000, confidence: float = 0.95, seed: int = 0
) -> pd.DataFrame:
    """P(X > Y) for every pair of variants X < Y (sorted; P(Y > X) = 1 - P(X > Y)), over the
    tasks both have runs on: rows x, y, tasks, probability, low, high. A pair with no task in
    common is left out."""
    rows = []
    for x, y in combinations(sorted(scores["variant"].unique()), 2):
        common = sorted(
            set(scores.loc[scores["variant"] == x, "task"]) & set(scores.loc[scores["variant"] == y, "task"])
        )
        if not common:
            continue
        point, low, high = probability_of_improvement_ci(
            _strata(scores, x, common), _strata(scores, y, common), n_boot, confidence, seed
        )
        rows.append({"x": x, "y": y, "tasks": len(common), "probability": point, "low": low, "high": high})
    return pd.DataFrame(rows, columns=["x", "y", "tasks", "probability", "low", "high"])


# The training counters a sample-efficiency curve can be drawn against (progress.csv columns).
EFFICIENCY_AXES = ("env_steps", "updates")


def iqm_curves(
    progress: pd.DataFrame, runs: pd.DataFrame, n_boot: int = 2000, confidence: float = 0.95, seed: int = 0
) -> pd.DataFrame:
    """IQM over runs of test success at every epoch of every variant, with its stratified
    (by task) bootstrap CI: rows variant, epoch, iqm, low, high, runs, and the median over
    those runs of each EFFICIENCY_AXES counter at that epoch (the x of the curve: runs of a
    variant step their epochs alike, so binning by epoch loses little). An epoch counts the
    runs that reached it."""
    axes = [c for c in EFFICIENCY_AXES if c in progress]
    frame = progress[["run", "epoch", "test_success", *axes]].merge(runs[["run", "task", "variant"]], on="run")
    rows = []
    for (variant, epoch), cell in frame.groupby(["variant", "epoch"], sort=True):
        strata = [g["test_success"].to_numpy(dtype=float) for _, g in cell.groupby("task", sort=True)]
        point, low, high = aggregate_ci(strata, iqm_of, n_boot, confidence, seed)
        rows.append(
            {
                "variant": variant,
                "epoch": epoch,
                "iqm": point,
                "low": low,
                "high": high,
                "runs": len(cell),
                **{c: float(cell[c].median()) for c in axes},
            }
        )
    return pd.DataFrame(rows, columns=["variant", "epoch", "iqm", "low", "high", "runs", *axes])


def plot_aggregate_intervals(table: pd.DataFrame, confidence: float = 0.95) -> Figure:
    """One panel per metric (METRICS order), a point and CI bar per variant (top to bottom in
    sorted order). Line i of a panel is variant i, so tests can read the data back."""
    variants = sorted(table["variant"].unique())
    fig, axes = plt.subplots(1, len(METRICS), figsize=(14, 0.45 * len(variants) + 1.6), sharey=True, squeeze=False)
    y = np.arange(len(variants))[::-1]
    for ax, name in zip(axes[0], METRICS, strict=True):
        rows = table[table["metric"] == name].set_index("variant").loc[variants]
        for i, (yi, (_, row)) in enumerate(zip(y, rows.iterrows(), strict=True)):
            color = f"C{i % 10}"
            ax.plot([row["low"], row["high"]], [yi, yi], color=color, linewidth=6, alpha=0.5, solid_capstyle="butt")
            ax.plot([row["value"]], [yi], "|", color="black", markersize=14)
        ax.set(title=name + (" (lower is better)" if name == "optimality gap" else ""), xlim=(-0.02, 1.02))
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(y, variants)
    fig.suptitle(
        f"final test success over tasks and runs: point estimate and {confidence:.0%} stratified bootstrap CI",
        fontsize="medium",
    )
    fig.tight_layout()
    return fig


def plot_performance_profiles(profiles: pd.DataFrame, confidence: float = 0.95) -> Figure:
    """F(tau) per variant (sorted), its CI band shaded."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for variant, data in profiles.groupby("variant", sort=True):
        (line,) = ax.plot(data["tau"], data["fraction"], label=variant)
        ax.fill_between(data["tau"], data["low"], data["high"], color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set(
        xlabel="final test success tau",
        ylabel="fraction of runs with success > tau",
        xlim=(0, 1),
        ylim=(-0.02, 1.02),
        title=f"performance profiles, {confidence:.0%} CI shaded",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def plot_improvement(table: pd.DataFrame, confidence: float = 0.95) -> Figure:
    """P(X > Y) per pair (top to bottom in the table's order), its CI bar, 0.5 marked."""
    labels = [f"P({x} > {y})" for x, y in zip(table["x"], table["y"], strict=True)]
    fig, ax = plt.subplots(figsize=(9, 0.35 * len(labels) + 1.4))
    y = np.arange(len(labels))[::-1]
    ax.hlines(y, table["low"], table["high"], linewidth=6, alpha=0.5, color="C0")
    ax.plot(table["probability"], y, "|", color="black", markersize=12)
    ax.axvline(0.5, color="grey", linestyle="--", linewidth=1)
    ax.set_yticks(y, labels, fontsize="small")
    ax.set(
        xlim=(0, 1), xlabel="probability of improvement", title=f"P(X > Y), {confidence:.0%} stratified bootstrap CI"
    )
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    return fig


def plot_iqm_curves(curves: pd.DataFrame, confidence: float = 0.95) -> Figure:
    """IQM test success against each EFFICIENCY_AXES counter (one panel each), a line per
    variant (sorted) with its CI band."""
    axes_present = [c for c in EFFICIENCY_AXES if c in curves]
    fig, axes = plt.subplots(1, len(axes_present), figsize=(14, 4.2), squeeze=False)
    for ax, counter in zip(axes[0], axes_present, strict=True):
        for variant, data in curves.groupby("variant", sort=True):
            (line,) = ax.plot(data[counter], data["iqm"], label=variant)
            ax.fill_between(data[counter], data["low"], data["high"], color=line.get_color(), alpha=0.2, linewidth=0)
        label = "env steps (summed over MPI ranks)" if counter == "env_steps" else "updates (per rank)"
        ax.set(xlabel=label, ylabel="IQM test success", ylim=(-0.02, 1.02))
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize="small")
    fig.suptitle(
        f"sample efficiency: IQM over runs at each epoch, {confidence:.0%} stratified bootstrap CI shaded",
        fontsize="medium",
    )
    fig.tight_layout()
    return fig


def _pct(x: float) -> str:
    return f"{100 * x:.1f} %"


def format_aggregate_table(table: pd.DataFrame) -> pd.DataFrame:
    """The aggregates as the report shows them: one row per variant, 'value (low, high)' in
    percent per metric."""
    rows = []
    for variant, cells in table.groupby("variant", sort=True):
        row = {"variant": variant, "tasks": int(cells["tasks"].iloc[0]), "runs": int(cells["runs"].iloc[0])}
        for _, cell in cells.iterrows():
            row[f"{cell['metric']} (95 % CI)"] = f"{_pct(cell['value'])} ({_pct(cell['low'])}, {_pct(cell['high'])})"
        rows.append(row)
    return pd.DataFrame(rows)


def format_improvement_table(table: pd.DataFrame) -> pd.DataFrame:
    """P(X > Y) rows as the report shows them: the pair, tasks, 'p (low, high)'."""
    return pd.DataFrame(
        {
            "X": table["x"],
            "Y": table["y"],
            "tasks": table["tasks"],
            "P(X > Y) (95 % CI)": [
                f"{p:.2f} ({a:.2f}, {b:.2f})"
                for p, a, b in zip(table["probability"], table["low"], table["high"], strict=True)
            ],
        }
    )
