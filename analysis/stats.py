"""Final success per task and variant: median [IQR] over seeds, and the interquartile mean
(IQM) with a stratified bootstrap 95 % confidence interval (Agarwal et al. 2021), beside
the thesis's figure (docs/environments.md, Thesis results).

"Stratified" = the bootstrap resamples seeds within each stratum (task) independently, so
an aggregate over tasks keeps every task's weight; for a single task x variant cell it is
the ordinary bootstrap over that cell's seeds.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pandas as pd

from octosweep.member_aggregate import interquartile_mean, iqm

# docs/environments.md, Thesis results: what the thesis reports, as (upper bound on success, text). The room
# tasks all had zero success; RandomDirection stayed below 20 % for all four variants.
THESIS_FINAL_SUCCESS: dict[str, tuple[float, str]] = {
    "RandomDirection": (0.20, "< 20 % (fig. 4.2, all four variants, 100 epochs)"),
    "EmptyDeterministic": (0.0, "0 %"),
    "EmptyRandomized": (0.0, "0 %"),
    "WallBlind": (0.0, "0 %"),
    "WallNear": (0.0, "0 %"),
    "WallFar": (0.0, "0 %"),
}


def median_iqr(grouped: pd.core.groupby.SeriesGroupBy) -> pd.DataFrame:
    """Median, quartiles and count of each group: the summary every figure draws."""
    return pd.DataFrame(
        {"median": grouped.median(), "q25": grouped.quantile(0.25), "q75": grouped.quantile(0.75), "n": grouped.count()}
    ).reset_index()


def stratified_bootstrap_iqm(
    strata: Sequence[np.ndarray], n_boot: int = 2000, confidence: float = 0.95, seed: int = 0
) -> tuple[float, float, float]:
    """IQM of all strata pooled, and its percentile bootstrap CI from resampling every
    stratum with replacement (its own size) independently. Returns (iqm, low, high)."""
    rng = np.random.default_rng(seed)
    arrays = [np.asarray(s, dtype=float) for s in strata]
    point = iqm(np.concatenate(arrays))
    # All resamples at once: row b of `samples` is bootstrap replicate b.
    samples = np.concatenate([a[rng.integers(0, a.size, size=(n_boot, a.size))] for a in arrays], axis=1)
    boots = interquartile_mean(samples, axis=1)
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(boots, [alpha, 1.0 - alpha])
    return point, float(low), float(high)


def final_success(runs: pd.DataFrame) -> pd.DataFrame:
    """Completed runs with their final test success (result.json's final_test_success)."""
    done = runs[runs["status"] == "complete"]
    return done[["run", "task", "variant", "seed", "final_test_success"]].dropna(subset=["final_test_success"])


def success_table(runs: pd.DataFrame, n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """One row per task and variant: n seeds, median, q25, q75, IQM, its 95 % CI, the
    thesis's figure and whether our median beats (exceeds) it; plus an "all tasks" row per
    variant whose IQM CI is bootstrapped stratified by task."""
    final = final_success(runs)
    rows = []
    for (task, variant), cell in final.groupby(["task", "variant"], sort=True):
        rows.append(_row(task, variant, [cell["final_test_success"].to_numpy()], n_boot, seed))
    if final["task"].nunique() > 1:
        for variant, cells in final.groupby("variant", sort=True):
            strata = [c["final_test_success"].to_numpy() for _, c in cells.groupby("task")]
            rows.append(_row("all tasks", variant, strata, n_boot, seed))
    return pd.DataFrame(
        rows,
        columns=[
            "task",
            "variant",
            "n",
            "median",
            "q25",
            "q75",
            "iqm",
            "iqm_low",
            "iqm_high",
            "thesis",
            "beats_thesis",
        ],
    )


def _row(task: str, variant: str, strata: list[np.ndarray], n_boot: int, seed: int) -> dict:
    pooled = np.concatenate(strata)
    point, low, high = stratified_bootstrap_iqm(strata, n_boot=n_boot, seed=seed)
    bound, text = THESIS_FINAL_SUCCESS.get(task, (np.nan, ""))
    median = float(np.median(pooled))
    return {
        "task": task,
        "variant": variant,
        "n": pooled.size,
        "median": median,
        "q25": float(np.quantile(pooled, 0.25)),
        "q75": float(np.quantile(pooled, 0.75)),
        "iqm": point,
        "iqm_low": low,
        "iqm_high": high,
        "thesis": text,
        "beats_thesis": bool(median > bound) if np.isfinite(bound) else None,
    }


def format_success_table(table: pd.DataFrame) -> pd.DataFrame:
    """The table as the report shows it: percentages, 'median [q25, q75]', 'IQM (95 % CI)'."""

    def pct(x: float) -> str:
        return f"{100 * x:.1f} %"

    return pd.DataFrame(
        {
            "task": table["task"],
            "variant": table["variant"],
            "seeds": table["n"],
            "median [IQR]": [
                f"{pct(m)} [{pct(a)}, {pct(b)}]"
                for m, a, b in zip(table["median"], table["q25"], table["q75"], strict=True)
            ],
            "IQM (95 % CI)": [
                f"{pct(m)} ({pct(a)}, {pct(b)})"
                for m, a, b in zip(table["iqm"], table["iqm_low"], table["iqm_high"], strict=True)
            ],
            "thesis (2018)": table["thesis"],
            "median above thesis": table["beats_thesis"].map({True: "yes", False: "no"}).fillna(""),
        }
    )


# What time to solve is counted in (result.json's solved: updates and env steps summed over ranks).
SOLVE_COSTS = ("wall_s", "cpu_s", "updates", "env_steps")


def solved_quantile(values: Sequence[float | None], q: float) -> float | None:
    """The ``q`` quantile (linear interpolation) of times to solve, a run never solved (None
    or NaN) counting as slower than every solved one; None where the quantile falls on or
    between unsolved runs."""
    if len(values) == 0:
        return None
    ordered = sorted(math.inf if v is None or (isinstance(v, float) and math.isnan(v)) else float(v) for v in values)
    pos = q * (len(ordered) - 1)
    lo, hi = math.floor(pos), math.ceil(pos)
    if math.isinf(ordered[hi]):
        return None
    return ordered[lo] + (pos - lo) * (ordered[hi] - ordered[lo])


def time_to_solve_table(runs: pd.DataFrame) -> pd.DataFrame:
    """One row per task and variant of the runs that record when they solved: runs, solved
    runs, and the median, q25 and q75 of each cost (see solved_quantile for unsolved runs)."""
    columns = [
        "task",
        "variant",
        "runs",
        "solved",
        "threshold",
        *[f"{c}_{n}" for c in SOLVE_COSTS for n in ("median", "q25", "q75")],
    ]
    if "solved_threshold" not in runs:
        return pd.DataFrame(columns=columns)
    done = runs[runs["status"] == "complete"].dropna(subset=["solved_threshold"])
    rows = []
    for (task, variant), cell in done.groupby(["task", "variant"], sort=True):
        row = {
            "task": task,
            "variant": variant,
            "runs": len(cell),
            "solved": int(cell["solved_epoch"].notna().sum()),
            "threshold": float(cell["solved_threshold"].iloc[0]),
        }
        for cost in SOLVE_COSTS:
            values = cell[f"solved_{cost}"].tolist()
            for name, q in (("median", 0.5), ("q25", 0.25), ("q75", 0.75)):
                row[f"{cost}_{name}"] = solved_quantile(values, q)
        rows.append(row)
    return pd.DataFrame(rows, columns=columns)


def format_time_to_solve_table(table: pd.DataFrame) -> pd.DataFrame:
    """'median [q25, q75]' per cost, '-' where a quantile falls on unsolved runs."""

    def number(v: float | None) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:,.0f}" if v >= 100 else f"{v:.1f}"

    out = {
        "task": table["task"],
        "variant": table["variant"],
        "solved": [f"{s} / {n}" for s, n in zip(table["solved"], table["runs"], strict=True)],
    }
    for cost, label in zip(SOLVE_COSTS, ("wall seconds", "CPU seconds", "updates", "env steps"), strict=True):
        out[f"{label}: median [IQR]"] = [
            f"{number(m)} [{number(a)}, {number(b)}]"
            for m, a, b in zip(table[f"{cost}_median"], table[f"{cost}_q25"], table[f"{cost}_q75"], strict=True)
        ]
    return pd.DataFrame(out)


def headline_table(runs: pd.DataFrame, n_boot: int = 2000, seed: int = 0) -> pd.DataFrame:
    """The table a report opens with: per task and variant, final success (seeds, median
    [IQR], IQM with its 95 % CI), time to solve where runs record it (solved runs of all,
    env steps to solve: median [IQR]) and the thesis's figure beside them."""
    success = format_success_table(success_table(runs, n_boot=n_boot, seed=seed))
    solve = time_to_solve_table(runs)
    if solve.empty:
        return success
    steps = "env steps to solve: median [IQR]"
    shown = format_time_to_solve_table(solve).rename(columns={"env steps: median [IQR]": steps})
    merged = success.merge(shown[["task", "variant", "solved", steps]], on=["task", "variant"], how="left")
    columns = [
        "task",
        "variant",
        "seeds",
        "median [IQR]",
        "IQM (95 % CI)",
        "solved",
        steps,
        "thesis (2018)",
        "median above thesis",
    ]
    return merged[columns].fillna("")
