"""The results page of a search's validation (``python -m octosweep.validate``, octosweep/validate.py).

The incumbent (the study's best trial's params) and the baselines, each on the test seeds
of every task, scored by what the protocol asks of them: CPU seconds to solve
(result.json's ``solved.cpu_s``, summed over MPI ranks). Per task and configuration: solved
seeds (n/N), the median [IQR] of the time to solve, its IQM with a stratified bootstrap 95 %
CI (Agarwal et al. 2021, analysis/aggregates.py), final test success; then P(incumbent
faster than baseline) per baseline with its CI, the search's own cost, the searched keys'
values of every configuration, and the commands that reproduce it all.

An unsolved run has no time to solve. For the IQM, its CI and P(...) it counts as its budget
times its ``objective.unsolved_penalty``: the budget is ``stop.max_cost`` where the run
counts cost in CPU seconds (``objective.unit=cpu_s``), else the CPU seconds it ran. The
median [IQR] ranks it slower than every solved run ("unsolved" where a quartile falls on
one), as analysis.stats does. The page says so.
"""

from __future__ import annotations

import glob
import json
import math
import shlex
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import pandas as pd

from analysis.aggregates import aggregate_ci, iqm_of, probability_of_improvement_ci
from analysis.figures import Figure, figure_png, plt
from analysis.load import find_run_dirs, load_runs
from analysis.stats import solved_quantile
from octosweep.files import atomic_write, write_text
from octosweep.provenance import source_commit

if TYPE_CHECKING:
    from octosweep.validate import Job, Plan

N_BOOT = 2000
CONFIDENCE = 0.95
PAGE, FIGURE, TABLE = "README.md", "validation.png", "runs.csv"
# Fewer test seeds than this make a page, not a claim.
CLAIM_SEEDS = 10
DPI = 80


def _last_cpu_s(run_dir: Path) -> float | None:
    """The CPU seconds a run had spent at its last finished epoch (None: no epoch yet)."""
    try:
        progress = pd.read_csv(run_dir / "progress.csv")
    except (OSError, ValueError):
        return None
    if progress.empty or "cpu_s" not in progress:
        return None
    return float(progress["cpu_s"].iloc[-1])


def _patience(run_dir: Path) -> Any:
    try:
        return (json.loads((run_dir / "result.json").read_text()).get("solved") or {}).get("patience")
    except (OSError, ValueError):
        return None


def _value(row: dict[str, Any], key: str) -> Any:
    """A searched key's config value in a run (a config group: its ``name``)."""
    if key in row:
        return row[key]
    return row.get(f"{key}.name")


def validation_runs(plan: Plan, located: Sequence[tuple[Job, Path | None]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One row per validation job: configuration, task, seed, status, solved, cpu_to_solve,
    budget, penalty, score (CPU seconds, unsolved penalised), final_test_success, cpu_s, the
    searched keys' values (``value:<key>``); and the load's issues."""
    finished = [d for _, d in located if d is not None and (d / "result.json").is_file()]
    loaded = load_runs([glob.escape(str(d)) for d in finished]) if finished else None
    by_path = {Path(r["path"]).resolve(): r for r in loaded.runs.to_dict("records")} if loaded else {}
    issues = loaded.issues if loaded is not None else pd.DataFrame(columns=["run", "path", "problem", "action"])
    skipped = {Path(p).resolve(): problem for p, problem, action in issues[["path", "problem", "action"]].values
               if action == "run skipped"}  # fmt: skip
    task_names = sorted({str(r["task"]) for r in by_path.values() if r.get("task") is not None})
    rows = []
    for job, run_dir in located:
        row: dict[str, Any] = {
            "configuration": job.configuration,
            "task": job.variant or (task_names[0] if len(task_names) == 1 else "the task"),
            "seed": job.seed,
            "run_dir": str(run_dir) if run_dir is not None else "",
            "cpu_s": _last_cpu_s(run_dir) if run_dir is not None else None,
        }
        record = by_path.get(run_dir.resolve()) if run_dir is not None else None
        if run_dir is None:
            row["status"] = "not run"
        elif record is None:
            reason = skipped.get(run_dir.resolve())
            row["status"] = f"skipped: {reason}" if reason else "no result.json (running, killed or failed)"
        elif record["status"] != "complete":
            row["status"] = str(record["status"])
        else:
            row["status"] = "complete"
        if record is not None and row["status"] == "complete":
            solved = record.get("solved_cpu_s")
            solved = None if solved is None or (isinstance(solved, float) and math.isnan(solved)) else float(solved)
            max_cost = record.get("stop.max_cost")
            by_cost = str(record.get("objective.unit")) == "cpu_s" and max_cost is not None and not pd.isna(max_cost)
            budget = float(max_cost) if by_cost else row["cpu_s"]
            penalty = float(record.get("objective.unsolved_penalty") or 2.0)
            row.update(
                solved=solved is not None,
                cpu_to_solve=solved,
                budget=budget,
                budget_from="stop.max_cost" if by_cost else "spent",
                penalty=penalty,
                score=solved if solved is not None else (budget or 0.0) * penalty,
                final_test_success=record.get("final_test_success"),
                threshold=record.get("solved_threshold"),
                patience=_patience(run_dir) if run_dir is not None else None,
                commit=record.get("commit"),
                **{f"value:{key}": _value(record, key) for key in plan.searched},
            )
        rows.append(row)
    frame = pd.DataFrame(rows)
    for column in ("solved", "cpu_to_solve", "budget", "budget_from", "penalty", "score", "final_test_success",
                   "threshold", "patience", "commit"):  # fmt: skip
        if column not in frame:
            frame[column] = None
    frame["complete"] = frame["status"] == "complete"
    return frame, issues


def _seconds(v: float | None) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "unsolved"
    return f"{v:,.0f}" if abs(v) >= 100 else f"{v:.1f}" if abs(v) >= 1 else f"{v:.2g}"


def _clock(seconds: float) -> str:
    """``1h 52m`` (or ``7m 03s`` under an hour)."""
    minutes, secs = divmod(int(round(seconds)), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h {minutes:02d}m" if hours else f"{minutes}m {secs:02d}s"


def _pct(v: float) -> str:
    return f"{100 * v:.0f} %"


def _strata(cell: pd.DataFrame, tasks: Sequence[str], column: str = "score", sign: float = 1.0) -> list[list[float]]:
    """The complete runs' ``column`` per task (tasks without one left out)."""
    done = cell[cell["complete"]]
    strata = [sign * done.loc[done["task"] == t, column].to_numpy(dtype=float) for t in tasks]
    return [s.tolist() for s in strata if s.size]


def results_table(frame: pd.DataFrame, configurations: Sequence[str], tasks: Sequence[str]) -> pd.DataFrame:
    """Per task (and all tasks together, where there are several) and configuration: solved
    seeds, CPU seconds to solve median [IQR] and IQM (95 % CI), final test success."""
    rows = []
    for task in [*tasks, *(["all tasks"] if len(tasks) > 1 else [])]:
        for name in configurations:
            cell = frame[(frame["configuration"] == name) & ((frame["task"] == task) | (task == "all tasks"))]
            done = cell[cell["complete"]]
            times = [v if s else None for v, s in zip(done["cpu_to_solve"], done["solved"], strict=True)]
            missing = len(cell) - len(done)
            solved = f"{int(done['solved'].sum())}/{len(cell)}" + (f" ({missing} without result)" if missing else "")
            median = iqm = success = "-"
            if len(done):
                quartiles = [solved_quantile(times, q) for q in (0.5, 0.25, 0.75)]
                median = f"{_seconds(quartiles[0])} [{_seconds(quartiles[1])}, {_seconds(quartiles[2])}]"
                point, low, high = aggregate_ci(_strata(cell, tasks), iqm_of, N_BOOT, CONFIDENCE)
                iqm = f"{_seconds(point)} ({_seconds(low)}, {_seconds(high)})"
                fs = done["final_test_success"].astype(float)
                success = f"{_pct(fs.median())} [{_pct(fs.quantile(0.25))}, {_pct(fs.quantile(0.75))}]"
            rows.append(
                {
                    "task": task,
                    "configuration": name,
                    "solved": solved,
                    "CPU s to solve: median [IQR]": median,
                    "CPU s to solve: IQM (95 % CI)": iqm,
                    "final test success: median [IQR]": success,
                }
            )
    return pd.DataFrame(rows)


def improvement_table(frame: pd.DataFrame, configurations: Sequence[str], tasks: Sequence[str]) -> pd.DataFrame:
    """P(incumbent faster than baseline) per baseline, over all tasks both have runs on (and
    per task where there are several): score = minus CPU seconds to solve, ties 1/2."""
    incumbent, rows = configurations[0], []
    mine = frame[frame["configuration"] == incumbent]
    for baseline in configurations[1:]:
        theirs = frame[frame["configuration"] == baseline]
        common = [t for t in tasks if _strata(mine, [t]) and _strata(theirs, [t])]
        for scope in [common, *([[t] for t in common] if len(common) > 1 else [])]:
            if not scope:
                continue
            x, y = _strata(mine, scope, sign=-1.0), _strata(theirs, scope, sign=-1.0)
            point, low, high = probability_of_improvement_ci(x, y, N_BOOT, CONFIDENCE)
            rows.append(
                {
                    "baseline": baseline,
                    "tasks": scope[0] if len(scope) == 1 else f"all {len(scope)}",
                    "runs (incumbent / baseline)": f"{sum(map(len, x))} / {sum(map(len, y))}",
                    f"P({incumbent} faster) (95 % CI)": f"{point:.2f} ({low:.2f}, {high:.2f})",
                }
            )
    return pd.DataFrame(rows)


def _shown_value(values: pd.Series) -> str:
    def one(v: Any) -> str:
        if isinstance(v, (float, np.floating)):
            return f"{v:.4g}"
        return "null" if v is None else str(v)

    distinct = list(dict.fromkeys(one(v) for v in values))
    return " / ".join(distinct) if distinct else "-"


def values_table(frame: pd.DataFrame, configurations: Sequence[str], searched: Sequence[str]) -> pd.DataFrame:
    """The searched keys' values in each configuration's runs (composed config values;
    " / " between values that differ from task to task)."""
    rows = []
    for key in searched:
        row = {"key": key}
        for name in configurations:
            done = frame[(frame["configuration"] == name) & frame["complete"]]
            column = f"value:{key}"
            row[name] = _shown_value(done[column]) if column in done else "-"
        rows.append(row)
    return pd.DataFrame(rows, columns=["key", *configurations])


def search_cost(plan: Plan, out: Path) -> tuple[int, float]:
    """The search's own runs (every run dir under the sweep dir but the validation's) and the
    CPU seconds they spent: the sum of each one's last progress.csv ``cpu_s``."""
    apart = [plan.sweep_dir / "validation", out.absolute(), *(c.sweep_dir for c in plan.configurations)]
    runs, total = 0, 0.0
    for run_dir in find_run_dirs(plan.sweep_dir):
        if any(run_dir.absolute().is_relative_to(a) for a in apart):
            continue
        runs += 1
        total += _last_cpu_s(run_dir) or 0.0
    return runs, total


def plot_scores(frame: pd.DataFrame, configurations: Sequence[str], tasks: Sequence[str]) -> Figure:
    """A panel per task: each configuration's runs (o solved, x unsolved at its budget x
    penalty) and the IQM with its CI (bar)."""
    fig, axes = plt.subplots(
        1, len(tasks), figsize=(4.2 * len(tasks) + 1.5, 0.55 * len(configurations) + 1.6), squeeze=False, sharey=True
    )
    rows = np.arange(len(configurations))[::-1]
    for ax, task in zip(axes[0], tasks, strict=True):
        for i, (y, name) in enumerate(zip(rows, configurations, strict=True)):
            cell = frame[(frame["configuration"] == name) & (frame["task"] == task) & frame["complete"]]
            color = f"C{i % 10}"
            if len(cell):
                point, low, high = aggregate_ci([cell["score"].astype(float).tolist()], iqm_of, N_BOOT, CONFIDENCE)
                ax.plot([low, high], [y, y], color=color, linewidth=7, alpha=0.35, solid_capstyle="butt")
                ax.plot([point], [y], "|", color="black", markersize=14)
            jitter = np.linspace(-0.15, 0.15, len(cell)) if len(cell) > 1 else np.zeros(len(cell))
            solved = cell["solved"].to_numpy(dtype=bool)
            scores = cell["score"].to_numpy(dtype=float)
            ax.plot(scores[solved], y + jitter[solved], "o", color=color, markersize=5)
            ax.plot(scores[~solved], y + jitter[~solved], "x", color=color, markersize=6)
        ax.set(title=task, xlabel="CPU s to solve (x: unsolved, budget x penalty)")
        ax.set_xlim(left=0)
        ax.grid(axis="x", alpha=0.3)
    axes[0][0].set_yticks(rows, list(configurations))
    fig.suptitle(f"each run, and the IQM with its {100 * CONFIDENCE:.0f} % bootstrap CI", fontsize="medium")
    fig.tight_layout()
    return fig


def markdown_table(frame: pd.DataFrame) -> str:
    """A DataFrame as a GitHub markdown table (``|`` in cells escaped)."""

    def cell(x: Any) -> str:
        return str(x).replace("|", "\\|")

    lines = ["| " + " | ".join(map(cell, frame.columns)) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(cell(x) for x in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def every_run(frame: pd.DataFrame, shown: Any) -> pd.DataFrame:
    """The runs table of the page's end: one row per job, as shown."""

    def each(column: str, show: Any) -> list[str]:
        return [show(v) if c else "-" for v, c in zip(frame[column], frame["complete"], strict=True)]

    return pd.DataFrame(
        {
            "configuration": frame["configuration"],
            "task": frame["task"],
            "seed": frame["seed"],
            "status": frame["status"],
            "solved": each("solved", lambda v: "yes" if v else "no"),
            "CPU s to solve": each("cpu_to_solve", _seconds),
            "score (CPU s)": each("score", _seconds),
            "final test success": each("final_test_success", _pct),
            "run dir": [f"`{shown(Path(p))}`" if p else "-" for p in frame["run_dir"]],
        }
    )


def _code(overrides: Sequence[str]) -> str:
    return f"`{' '.join(overrides)}`" if overrides else "none"


def _scoring(frame: pd.DataFrame) -> str:
    done = frame[frame["complete"]]
    rules = sorted({(float(t), p) for t, p in zip(done.get("threshold", []), done.get("patience", []), strict=True)})
    solved = "; ".join(f"test success >= {t:g} for {p} epoch(s) in a row" for t, p in rules) or "-"
    budgets = set(done["budget_from"])
    penalties = sorted({float(p) for p in done["penalty"]})
    budget = (
        "`stop.max_cost` (CPU seconds)"
        if budgets == {"stop.max_cost"}
        else "the CPU seconds it ran (its budget in epochs)"
        if budgets == {"spent"}
        else "`stop.max_cost` where the runs count cost in CPU seconds, else the CPU seconds it ran"
    )
    return (
        f"A run is solved at its first epoch with {solved} (result.json `solved`: `stop.threshold`, else "
        f"`objective.threshold`); its time to solve is the CPU seconds it had spent by then (`solved.cpu_s`, "
        f"summed over MPI ranks). **An unsolved run counts as its budget x `objective.unsolved_penalty`** "
        f"(budget: {budget}; penalty {', '.join(f'{p:g}' for p in penalties) or '-'}) in the IQM, its CI and "
        f'P(...); the median [IQR] ranks it slower than every solved run ("unsolved" where a quartile falls '
        f"on one). CIs: stratified bootstrap over seeds within each task, {N_BOOT} resamples, "
        f"{100 * CONFIDENCE:.0f} %; P(X faster than Y): the chance that a run of X, drawn at random, solves sooner "
        "than one of Y (ties 1/2), averaged over tasks."
    )


def write_page(plan: Plan, located: Sequence[tuple[Job, Path | None]], out: str | Path) -> tuple[Path, int]:
    """README.md (and validation.png, runs.csv) in ``out``; returns the page and how many
    jobs have no complete run."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    frame, issues = validation_runs(plan, located)
    configurations = [c.name for c in plan.configurations]
    tasks = list(dict.fromkeys(frame["task"]))
    frame.drop(columns=["complete"]).to_csv(out / TABLE, index=False)
    missing = frame[~frame["complete"]]
    trial = plan.incumbent
    states = ", ".join(f"{n} {state}" for state, n in plan.trials.items() if n)
    search_runs, search_cpu = search_cost(plan, out)
    validation_cpu = float(frame["cpu_s"].fillna(0).sum())
    python = plan.python()
    shown = plan.shown
    default_out = (plan.sweep_dir / "validation").absolute() == out.absolute()
    validate = [
        python,
        "-m",
        "octosweep.validate",
        shown(plan.sweep_dir),
        *([] if default_out else ["--out", shown(out)]),
    ]
    baselines = "; ".join(f"**{c.name}** ({_code(c.overrides)})" for c in plan.configurations[1:]) or "none"
    extra = f"the validation overrides {_code(plan.extra)}" if plan.extra else "no validation overrides"
    lines = [
        f"# Validation of the search `{plan.study_name}`: its incumbent on held-out seeds",
        "",
        f"The incumbent is trial {trial['number']} of study `{plan.study_name}` (value {trial['value']:.6g}, "
        f"direction {plan.direction}; {states}) in `{shown(plan.sweep_dir)}`. It ran again on the **test seeds** "
        f"{', '.join(map(str, plan.test_seeds))}, apart from the tuning seeds "
        f"{', '.join(map(str, plan.tuning_seeds))}, on every task ({', '.join(f'`{t}`' for t in tasks)}), beside "
        f"the baselines {baselines}. Every run has the search's fixed overrides ({_code(plan.fixed)}) and "
        f"{extra}. Written {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC at "
        f"commit {source_commit() or 'unknown'}; the runs ran at "
        f"{', '.join(sorted({str(c) for c in frame.get('commit', pd.Series()).dropna()})) or '-'}.",
        "",
    ]
    if len(plan.test_seeds) < CLAIM_SEEDS:
        lines += [
            f"Only {len(plan.test_seeds)} test seeds: too few for a claim (a real preset has {CLAIM_SEEDS}+).",
            "",
        ]
    lines += [
        "## Time to solve and final success",
        "",
        _scoring(frame),
        "",
        markdown_table(results_table(frame, configurations, tasks)),
        "",
    ]
    if frame["complete"].any():
        atomic_write(out / FIGURE, lambda f: f.write(figure_png(plot_scores(frame, configurations, tasks), dpi=DPI)))
        lines += [f"![each run's CPU seconds to solve, per task and configuration]({FIGURE})", ""]
    lines += ["## P(incumbent faster than baseline)", ""]
    improvement = improvement_table(frame, configurations, tasks)
    lines += [markdown_table(improvement) if len(improvement) else "No baseline with complete runs on a task.", ""]
    lines += [
        "## What it cost",
        "",
        f"The search: {search_runs} runs of its {sum(plan.trials.values())} trials, **{search_cpu:,.1f} CPU "
        f"seconds** ({search_cpu / 3600:.2f} CPU hours): the sum of each run's last `progress.csv` `cpu_s` "
        f"under `{shown(plan.sweep_dir)}`, the validation runs excluded. It ran for **{_clock(plan.wall_s)} of "
        "wall time**: the time in which some trial of its study ran (from the study's trial start and end "
        "times; pauses between sessions of a resumed study are not in it). This validation's "
        f"{int(frame['complete'].sum())} runs: {validation_cpu:,.1f} CPU seconds (runs made before, or by "
        "another search sharing the baselines, included).",
        "",
        "## The searched keys in each configuration",
        "",
        "The values the runs composed (config.yaml), the incumbent's sampled, the baselines' their presets' "
        "(with the search's fixed overrides).",
        "",
        markdown_table(values_table(frame, configurations, plan.searched)),
        "",
        "## Reproduce",
        "",
        "From the checkout root; each command skips finished runs and resumes killed ones.",
        "",
        "```bash",
        f"{shlex.join([python, *plan.search_command[1:]])}  # the search",
        f"{shlex.join(validate)}  # this page: starts what is missing, then writes it",
        "```",
        "",
        "The validation runs, one grid each (what the second command starts):",
        "",
        "```bash",
        *(shlex.join(plan.command(grid)) for c in plan.configurations for grid in plan.grids(c)),
        "```",
        "",
    ]
    if len(missing):
        lines += [f"## Runs without a result ({len(missing)}: left out above)", ""]
        table = missing[["configuration", "task", "seed", "status", "run_dir"]].assign(
            run_dir=[f"`{shown(Path(p))}`" if p else "-" for p in missing["run_dir"]]
        )
        lines += [markdown_table(table), ""]
    kept = issues[issues["action"] != "run skipped"] if len(issues) else issues
    if len(kept):
        lines += ["## Notes on runs", "", *(f"- `{shown(Path(p))}`: {q}" for p, q in kept[["path", "problem"]].values)]
        lines += [""]
    lines += [
        "<details><summary>Every run</summary>",
        "",
        markdown_table(every_run(frame, shown)),
        "",
        "</details>",
        "",
    ]
    page = out / PAGE
    write_text(page, "\n".join(lines))
    return page, len(missing)
