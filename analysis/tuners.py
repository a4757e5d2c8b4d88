"""The page that compares tuners at one budget (``python -m benchmarks.tuners``).

Each tuner (a sampler and a pruner) searched the same preset several times, with other
sampler seeds and the same CPU budget (``hydra.sweeper.max_cpu_s``), and each search's
incumbent was validated on the same test seeds beside the same baselines
(``python -m octosweep.validate``, whose ``runs.csv`` this reads). Per search: its trials, the
CPU seconds its runs spent, and its incumbent's test-seed figures (solved n/N and median CPU
seconds to solve per task, the IQM over all tasks with its stratified-bootstrap CI,
P(incumbent faster than each baseline)); per tuner, the same pooled over its repeats'
incumbents; and the baselines on the same seeds.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Sequence

import pandas as pd

from analysis.aggregates import aggregate_ci, iqm_of, probability_of_improvement_ci
from analysis.stats import solved_quantile
from analysis.validation import CONFIDENCE, N_BOOT, TABLE, _clock, _seconds, markdown_table, results_table, search_cost
from octosweep.files import write_text
from octosweep.provenance import source_commit


@dataclass
class Search:
    """One search of the comparison: its tuner, its repeat (sampler seed) and its sweep dir."""

    tuner: str
    repeat: int
    sweep_dir: Path


def _strata(runs: pd.DataFrame, tasks: Sequence[str]) -> list[list[float]]:
    """Scores (CPU seconds to solve, unsolved penalised) of complete runs, per task."""
    done = runs[runs["status"] == "complete"]
    return [done.loc[done["task"] == t, "score"].astype(float).tolist() for t in tasks if (done["task"] == t).any()]


def _solved(runs: pd.DataFrame) -> str:
    done = runs[runs["status"] == "complete"]
    return f"{int(done['solved'].astype(bool).sum())}/{len(runs)}"


def _median_value(runs: pd.DataFrame) -> float | None:
    """Median CPU seconds to solve, an unsolved run slower than every solved one (None where
    the median falls on one, or there is no run)."""
    done = runs[runs["status"] == "complete"]
    times = [float(v) if bool(s) else None for v, s in zip(done["cpu_to_solve"], done["solved"], strict=True)]
    return solved_quantile(times, 0.5) if times else None


def _median(runs: pd.DataFrame) -> str:
    return _seconds(_median_value(runs)) if len(runs) else "-"


def _ratio(theirs: float | None, mine: float | None) -> str:
    """How many times less ``mine`` is than ``theirs``: '-' where either median is unsolved."""
    return f"{theirs / mine:.1f}x" if theirs is not None and mine else "-"


def _iqm(strata: list[list[float]]) -> str:
    if not strata:
        return "-"
    point, low, high = aggregate_ci(strata, iqm_of, N_BOOT, CONFIDENCE)
    return f"{_seconds(point)} ({_seconds(low)}, {_seconds(high)})"


def _p_faster(mine: list[list[float]], theirs: list[list[float]]) -> str:
    if len(mine) != len(theirs) or not mine:
        return "-"
    point, low, high = probability_of_improvement_ci(
        [[-v for v in s] for s in mine], [[-v for v in s] for s in theirs], N_BOOT, CONFIDENCE
    )
    return f"{point:.2f} ({low:.2f}, {high:.2f})"


def read_search(search: Search) -> tuple[pd.DataFrame, dict[str, int], float, float, int]:
    """A search's validation runs (its runs.csv), its trials by state, the CPU seconds of its
    own runs, the wall seconds its trials ran in and its incumbent's trial number."""
    from octosweep.validate import read_plan

    table = search.sweep_dir / "validation" / TABLE
    if not table.is_file():
        raise ValueError(
            f"{table} is missing: validate the search first (python -m octosweep.validate {search.sweep_dir})"
        )
    plan = read_plan(search.sweep_dir)
    _, cpu = search_cost(plan, search.sweep_dir / "validation")
    return pd.read_csv(table), plan.trials, cpu, plan.wall_s, int(plan.incumbent["number"])


def comparison_tables(searches: Sequence[Search]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Per search, and per tuner over its repeats (with the baselines below): the incumbent's
    test-seed figures and what the search cost. The baselines' runs are the first search's
    (the searches share them)."""
    rows: list[dict] = []
    pooled: dict[str, list[tuple[pd.DataFrame, float]]] = {}
    baseline_runs, baselines, tasks = pd.DataFrame(), [], []
    for search in searches:
        runs, trials, cpu, wall_s, number = read_search(search)
        incumbent = runs[runs["configuration"] == "incumbent"]
        if not tasks:
            tasks = list(dict.fromkeys(runs["task"]))
            baseline_runs = runs[runs["configuration"] != "incumbent"]
            baselines = list(dict.fromkeys(baseline_runs["configuration"]))
        row = {
            "tuner": search.tuner,
            "repeat": search.repeat,
            "trials (complete / pruned / failed)": " / ".join(
                str(trials.get(state, 0)) for state in ("complete", "pruned", "fail")
            ),
            "search CPU s": f"{cpu:,.0f}",
            "search wall time": _clock(wall_s),
            "incumbent": f"trial {number}",
        }
        for task in tasks:
            cell = incumbent[incumbent["task"] == task]
            row[f"{task}: solved, median CPU s"] = f"{_solved(cell)}, {_median(cell)}"
        row["all tasks: solved, median CPU s"] = f"{_solved(incumbent)}, {_median(incumbent)}"
        mine = _strata(incumbent, tasks)
        row["IQM CPU s (95 % CI)"] = _iqm(mine)
        for name in baselines:
            theirs = baseline_runs[baseline_runs["configuration"] == name]
            row[f"median: {name}'s / this"] = _ratio(_median_value(theirs), _median_value(incumbent))
            row[f"P(faster than {name})"] = _p_faster(mine, _strata(theirs, tasks))
        rows.append(row)
        pooled.setdefault(search.tuner, []).append((incumbent, cpu))
    # Each tuner's incumbents pooled as one configuration beside the baselines, in the
    # validation page's table (all tasks together).
    labels = {tuner: f"{tuner}'s incumbents ({len(entries)} searches pooled)" for tuner, entries in pooled.items()}
    frame = pd.concat(
        [*(r.assign(configuration=labels[t]) for t, entries in pooled.items() for r, _ in entries), baseline_runs]
    )
    frame["complete"] = frame["status"] == "complete"
    frame["solved"] = frame["solved"].astype("boolean").fillna(False).astype(bool)
    table = results_table(frame, [*labels.values(), *baselines], tasks)
    summary = table[table["task"] == ("all tasks" if len(tasks) > 1 else tasks[0])].drop(columns="task")
    cpu = {labels[t]: f"{pd.Series([c for _, c in e]).median():,.0f}" for t, e in pooled.items()}
    summary["search CPU s: median of repeats"] = summary["configuration"].map(cpu).fillna("-")
    return pd.DataFrame(rows), summary.reset_index(drop=True)


def write_page(
    searches: Sequence[Search], out: Path, title: str, commands: Sequence[str], settings: Sequence[str]
) -> Path:
    """``out``/README.md: the two tables, how they were made and what they count."""
    per_search, per_tuner = comparison_tables(searches)
    out.mkdir(parents=True, exist_ok=True)
    per_search.to_csv(out / "searches.csv", index=False)
    now = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    lines = [
        f"# Results: {title}",
        "",
        "Generated by `python -m benchmarks.tuners`; do not edit by hand.",
        "",
        *[f"- {s}" for s in settings],
        f"- Page written {now} at commit {source_commit() or 'unknown'}.",
        "",
        "## Per tuner",
        "",
        "Each tuner's incumbents pooled over its repeats, beside the baselines, on the same test seeds and tasks. "
        "CPU seconds to solve: until test success first held `objective.threshold` for `stop.patience` epochs; "
        "the median ranks an unsolved run slower than every solved one, and the IQM (stratified bootstrap 95 % CI "
        "over tasks) counts it as its budget times `objective.unsolved_penalty`.",
        "",
        markdown_table(per_tuner),
        "",
        "## Per search",
        "",
        "Every search's own trials, CPU (the sum of its runs' last `cpu_s`) and wall time (while some trial of its "
        "study ran; pauses between sessions not counted), and its incumbent on the test seeds. "
        "P(faster): the probability that the incumbent's run of a task and seed is faster than a baseline's "
        "(ties 1/2), with its 95 % CI.",
        "",
        markdown_table(per_search),
        "",
        "## Commands",
        "",
        "```bash",
        *commands,
        "```",
        "",
    ]
    page = out / "README.md"
    write_text(page, "\n".join(lines))
    return page
