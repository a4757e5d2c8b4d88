"""``python -m analysis.report RUN_OR_SWEEP_DIRS... --out reports/<sweep>``: one
self-contained index.html (images embedded as base64 PNG) with every figure and table.

Sections, the answer first: the summary (final success and time to solve per task and
variant beside the thesis's figure, and the success curves), the aggregates over tasks and
runs with performance profiles and sample-efficiency curves (analysis.aggregates), the
probability of improvement between variants, time to solve in every unit, the per-step
metrics, octree trajectory plots, the planner reference (SPL), the Optuna study's own plots
and optimization_results.yaml when a root holds them, and last, folded, the runs, problems
and configs compared. Every table states the protocol behind its numbers (protocol_note).
Several sweeps given together are compared: each is a configuration (analysis.compare).
The parts that need a map re-create the evaluation env (the envs package); when that is
impossible the section says why instead of failing the report.
"""

from __future__ import annotations

import argparse
import base64
import html
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from analysis.aggregates import (
    aggregate_table,
    format_aggregate_table,
    format_improvement_table,
    improvement_table,
    iqm_curves,
    plot_aggregate_intervals,
    plot_improvement,
    plot_iqm_curves,
    plot_performance_profiles,
    profile_table,
)
from analysis.cli import run_command
from analysis.compare import compare_variants
from analysis.curves import plot_success_curves, success_curves
from analysis.env import eval_env_spec, make_eval_env
from analysis.figures import figure_png
from analysis.load import AnalysisError, RunSet, differing_keys, expand_roots, load_runs
from analysis.metrics import aggregate_metrics, plot_step_metrics
from analysis.octree_plot import env_occupancy, plot_octree_episode
from analysis.planner import PlannerLookup, episode_summary, planner_lookup, spl_table, spl_terms
from analysis.prepare import evaluation_steps, first_episode
from analysis.stats import final_success, format_time_to_solve_table, headline_table, time_to_solve_table
from analysis.trajectory3d import episode_figure, figures_html
from analysis.transfer import TRANSFER_DIR, evaluations, per_seed, transfer_matrix, transfer_table

# Optuna artefacts the sweeper leaves in a sweep directory (kept generic: any PNG there).
STUDY_DIRS = ("study", "optuna")
STUDY_RESULTS = "optimization_results.yaml"


@dataclass
class Report:
    """An HTML page under construction: sections of (title, body html)."""

    title: str
    sections: list[tuple[str, str]] = field(default_factory=list)

    def add(self, title: str, *parts: str) -> None:
        self.sections.append((title, "\n".join(parts)))

    def render(self) -> str:
        toc = "".join(f'<li><a href="#s{i}">{html.escape(t)}</a></li>' for i, (t, _) in enumerate(self.sections))
        body = "".join(
            f'<section id="s{i}"><h2>{html.escape(t)}</h2>\n{b}\n</section>\n' for i, (t, b) in enumerate(self.sections)
        )
        return (
            f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{html.escape(self.title)}</title>'
            f"<style>{_CSS}</style></head><body><h1>{html.escape(self.title)}</h1>"
            f'<ul class="toc">{toc}</ul>\n{body}</body></html>\n'
        )


_CSS = (
    "body{font-family:sans-serif;margin:2em;max-width:1500px}table{border-collapse:collapse;margin:1em 0}"
    "td,th{border:1px solid #ccc;padding:2px 6px;font-size:90%}th{background:#eee}img{max-width:100%}"
    "pre{background:#f6f6f6;padding:1em;overflow:auto}.note{color:#555}"
    # Long run names and config values wrap anywhere inside their cell instead of widening the
    # page; other tables break a word only where it would not fit at all.
    "td{overflow-wrap:break-word}table[data-table=runs] td,table[data-table=configs] td{overflow-wrap:anywhere}"
    "img.wide{width:100%}.protocol{color:#555;font-size:85%;font-style:italic}"
    "details{margin:1em 0}summary{cursor:pointer;color:#036}"
)


def table(frame: pd.DataFrame, name: str) -> str:
    """A DataFrame as an HTML table (values escaped) carrying data-table=name."""
    return frame.to_html(index=False, border=0, na_rep="", float_format=lambda x: f"{x:.3g}").replace(
        "<table", f'<table data-table="{html.escape(name)}"', 1
    )


def image(png: bytes, alt: str, wide: bool = False) -> str:
    """A PNG embedded as base64; ``wide`` stretches it to the page's width (the figures that matter)."""
    cls = ' class="wide"' if wide else ""
    return f'<p><img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}"{cls}></p>'


def folded(summary: str, *parts: str) -> str:
    """Parts hidden behind a one-line summary (<details>): the reference tables at the page's end."""
    return f"<details><summary>{html.escape(summary)}</summary>\n" + "\n".join(parts) + "\n</details>"


def _spread(values: pd.Series) -> str:
    """The values a column takes over runs: '4' when they agree, '2-4' for numbers that
    differ, 'a, b' otherwise; '?' when no run records it."""
    known = values.dropna()
    if known.empty:
        return "?"
    unique = sorted(known.unique(), key=str)
    show = [f"{v:g}" if isinstance(v, (float, np.floating)) else str(v) for v in unique]
    if len(unique) == 1:
        return show[0]
    if all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) for v in unique):
        return f"{min(unique):g}-{max(unique):g}"
    return ", ".join(show[:3]) + (f" and {len(show) - 3} more" if len(show) > 3 else "")


def protocol_note(runs: pd.DataFrame, cells: Sequence[str] = ("task", "variant")) -> str:
    """What the numbers of a table stand on, for its runs: seeds per cell, episodes per seed
    (test rollouts behind each epoch's and the final success, evaluation episodes), the
    budget, how env steps are counted and the code's commit."""
    done = runs[runs["status"] == "complete"]

    def column(key: str) -> pd.Series:
        return done[key] if key in done else pd.Series(dtype=object)

    seeds = done.groupby(list(cells)).size() if len(done) else pd.Series(dtype=int)
    evaluation = _spread(column("eval.n_episodes"))
    parts = [
        f"seeds per {' x '.join(cells)} cell: {_spread(seeds.astype(float))} ({len(done)} complete runs)",
        f"test success of an epoch, the final one included, from {_spread(column('protocol.n_test_rollouts'))} "
        f"test rollouts per rank x {_spread(column('mpi.ranks'))} rank(s)",
        f"evaluation episodes per seed (episodes.parquet): {'none' if evaluation == '?' else evaluation}",
        f"budget {_spread(column('epochs'))} epochs x {_spread(column('cycles_per_epoch'))} cycles x "
        f"{_spread(column('protocol.n_batches'))} batches (updates per rank; "
        f"{_spread(column('protocol.rollouts_per_cycle'))} rollouts per cycle), "
        f"epochs done: {_spread(column('epochs_done'))}",
        "env steps summed over MPI ranks",
        f"commit {_spread(column('commit')) if column('commit').notna().any() else 'not recorded'}",
    ]
    return f'<p class="protocol">{html.escape("Protocol: " + "; ".join(parts) + ".")}</p>'


def note(text: str) -> str:
    return f'<p class="note">{html.escape(text)}</p>'


def _runs_section(report: Report, runset: RunSet, runs: pd.DataFrame) -> None:
    columns = [
        c
        for c in (
            "run",
            "sweep",
            "task",
            "variant",
            "agent",
            "seed",
            "status",
            "epochs_done",
            "final_test_success",
            "best_test_success",
            "objective_name",
            "objective",
            "has_episodes",
        )
        if c in runs and (c != "sweep" or runs[c].nunique() > 1)
    ]
    skipped = int((runset.issues["action"] == "run skipped").sum())
    report.add(
        "Runs",
        folded(
            f"{len(runs)} runs loaded, {skipped} skipped: the runs table",
            protocol_note(runs),
            table(runs[columns], "runs"),
        ),
    )
    if len(runset.issues):
        report.add(
            "Problems (listed and skipped)", folded(f"{len(runset.issues)} problems", table(runset.issues, "issues"))
        )


def _configs_section(report: Report, runset: RunSet, runs: pd.DataFrame) -> None:
    keys = differing_keys(runs, runset.config_keys)
    if not keys:
        report.add("Configs compared", note("All runs share one config."))
        return
    shared = len(runset.config_keys) - len(keys)
    report.add(
        "Configs compared",
        folded(
            f"{len(keys)} config keys differ between runs ({shared} are shared by all): the differing ones",
            protocol_note(runs),
            table(runs[["run", *keys]].astype(str), "configs"),
        ),
    )


def _summary_section(report: Report, runset: RunSet, runs: pd.DataFrame, n_boot: int) -> None:
    """The answer first: final success and time to solve per task and variant beside the
    thesis's figure, then the success curves at the page's full width."""
    if runset.progress.empty:
        report.add("Summary", note("No progress rows."))
        return
    curves = success_curves(runset.progress, runs)
    n_tasks = curves["task"].nunique()
    ncols = min(n_tasks, 3)
    fig = plot_success_curves(curves, ncols=ncols)
    # Wide and short, whatever the task count, so that the page's width shows it at full size.
    fig.set_size_inches(14, 4.4 * -(-n_tasks // ncols))
    fig.tight_layout()
    solve = time_to_solve_table(runs)
    solved = (
        f" Solved: test success reached {', '.join(f'{t:g}' for t in sorted(solve['threshold'].unique()))} "
        "(for stop.patience epochs in a row); a run never solved counts as slower than every solved one, "
        "'-' where a quantile falls on unsolved runs."
        if not solve.empty
        else ""
    )
    skipped = int((runset.issues["action"] == "run skipped").sum())
    report.add(
        "Summary",
        note(f"{len(runs)} runs loaded" + (f", {skipped} skipped (see Problems at the end)." if skipped else ".")),
        note(
            "Final test success of completed runs per task and variant: median [IQR] over seeds; interquartile "
            f"mean with a stratified bootstrap 95 % CI ({n_boot} resamples; 'all tasks' rows are stratified "
            "by task); the thesis's figure beside it." + solved
        ),
        protocol_note(runs),
        table(headline_table(runs, n_boot=n_boot), "success"),
        "<h3>Success rate during training (thesis fig. 4.2)</h3>",
        image(figure_png(fig), "success curves", wide=True),
    )


def _aggregates_sections(report: Report, runset: RunSet, runs: pd.DataFrame, n_boot: int) -> None:
    """Aggregates over tasks and runs, performance profiles and IQM sample-efficiency curves
    (where there is more than one variant or task), and P(X > Y) between variants."""
    scores = final_success(runs).rename(columns={"final_test_success": "score"})
    if scores.empty or (scores["variant"].nunique() < 2 and scores["task"].nunique() < 2):
        return
    aggregates = aggregate_table(scores, n_boot=n_boot)
    parts = [
        note(
            "Final test success of completed runs, over all tasks and runs of each variant (Agarwal et al. 2021, "
            "'Deep RL at the Edge of the Statistical Precipice'): median, interquartile mean (IQM, the mean of the "
            "middle 50 %), mean and optimality gap (mean shortfall from success 1; lower is better), each with a "
            f"stratified bootstrap 95 % CI ({n_boot} resamples of the runs within each task)."
        ),
        protocol_note(runs),
        image(figure_png(plot_aggregate_intervals(aggregates)), "aggregate intervals", wide=True),
        table(format_aggregate_table(aggregates), "aggregates"),
        "<h3>Performance profiles</h3>",
        note(
            "Fraction of runs whose final test success exceeds tau, averaged over tasks; bands: pointwise "
            "stratified bootstrap 95 % CI."
        ),
        image(figure_png(plot_performance_profiles(profile_table(scores, n_boot=n_boot))), "performance profiles"),
    ]
    if not runset.progress.empty:
        curves = iqm_curves(runset.progress, runs[runs["status"] == "complete"], n_boot=n_boot)
        parts += [
            "<h3>Sample efficiency</h3>",
            note(
                "IQM of test success over the completed runs of each variant at each epoch, drawn at the median "
                "env steps (summed over MPI ranks) and updates (per rank) of that epoch; bands: stratified "
                "bootstrap 95 % CI."
            ),
            image(figure_png(plot_iqm_curves(curves)), "IQM sample-efficiency curves", wide=True),
        ]
    report.add("Aggregates over tasks and runs", *parts)
    if scores["variant"].nunique() < 2:
        return
    improvement = improvement_table(scores, n_boot=n_boot)
    report.add(
        "Probability of improvement",
        note(
            "P(X > Y): the chance that a run of X beats a run of Y on the same task, ties counting 1/2 (the "
            "Mann-Whitney U statistic over N x K pairs), averaged over the tasks both ran; 95 % CI from "
            "resampling X's and Y's runs within each task. P(Y > X) = 1 - P(X > Y)."
        ),
        protocol_note(runs),
        image(figure_png(plot_improvement(improvement)), "probability of improvement"),
        table(format_improvement_table(improvement), "improvement"),
    )


def _time_to_solve_section(report: Report, runs: pd.DataFrame) -> None:
    solve = time_to_solve_table(runs)
    if solve.empty:
        return  # runs from before result.json recorded when they solved
    thresholds = ", ".join(f"{t:g}" for t in sorted(solve["threshold"].unique()))
    report.add(
        "Time to solve",
        protocol_note(runs),
        note(
            f"Until test success first reached {thresholds} (for stop.patience epochs in a row), per task "
            "and variant over completed runs: median [IQR] of wall seconds, updates (per rank) and env "
            "steps (summed over MPI ranks). A run never solved counts as slower than every solved one; "
            "'-' where a quantile falls on unsolved runs."
        ),
        table(format_time_to_solve_table(solve), "time-to-solve"),
    )


def _metrics_section(report: Report, runset: RunSet, runs: pd.DataFrame) -> None:
    if runset.episodes.empty or "eval.max_step_size" not in runs:
        report.add(
            "Evaluation metrics per time step", note("No evaluation episodes (episodes.parquet + evaluation.json).")
        )
        return
    steps = evaluation_steps(runs, runset.episodes, ["task", "variant"])
    parts = []
    for task, data in steps.groupby("task", sort=True):
        parts.append(image(figure_png(plot_step_metrics(aggregate_metrics(data), str(task))), f"metrics {task}"))
    report.add("Evaluation metrics per time step (thesis 4.2.1)", *parts)


def _representatives(runs: pd.DataFrame) -> pd.DataFrame:
    """The first run (by id) with episodes of every task and variant."""
    with_eps = runs[runs["has_episodes"]].sort_values("run")
    return with_eps.groupby(["task", "variant"], sort=True).head(1)


def _map_sections(
    report: Report, runset: RunSet, runs: pd.DataFrame, max_octree_plots: int, planner_of: PlannerLookup
) -> None:
    """Octree plots (first episode of one run per task and variant) and the planner's SPL."""
    if runset.episodes.empty:
        return
    envs: dict[str, object] = {}
    problems: list[str] = []

    def env_of(run_id: str, path: str):
        """A run's evaluation env, one per distinct spec; None with a problem noted."""
        try:
            key = json.dumps(eval_env_spec(path), sort_keys=True)
            if key not in envs:
                envs[key] = make_eval_env(path)
            return envs[key]
        except AnalysisError as exc:
            problems.append(f"{run_id}: {exc}")
            return None

    plots, views = [], []
    for _, run in tqdm(_representatives(runs).head(max_octree_plots).iterrows(), desc="octree plots", leave=False):
        env = env_of(run["run"], run["path"])
        if env is None:
            continue
        first = first_episode(runset.episodes, run["run"])
        occupancy = env_occupancy(env, around=first)  # the path's neighbourhood only: what both views draw
        max_step = float(env.unwrapped.max_step_size)
        title = f"{run['task']} / {run['variant']} / {run['run']}, episode {first['episode'].iloc[0]}"
        plots.append(
            image(figure_png(plot_octree_episode(occupancy, first, max_step, title=title)), f"octree {run['run']}")
        )
        views.append(episode_figure(occupancy, first, max_step, title=title))
    # Each 3D view below its static projections; plotly's JavaScript comes with the first view only.
    plots = [f'{png}\n<div class="view3d">{view}</div>' for png, view in zip(plots, figures_html(views), strict=True)]
    report.add(
        "Octree trajectory plots (thesis figs. 4.3-4.11)",
        note(
            "Red: mean occupancy along the projected axis (unknown = 1). Blue circle start, green circle goal, "
            "blue lines steps, red crosses collisions, red square the max step size around the agent. "
            "Each is cropped to the path's neighbourhood; below it, a rotatable 3D view of the occupied voxels "
            "near the path (drag to rotate, scroll to zoom)."
        ),
        *plots,
        *(note(p) for p in problems),
    )

    problems.clear()
    summary = episode_summary(runset.episodes)
    lengths = np.full(len(summary), np.nan)
    thresholds = np.full(len(summary), np.nan)
    paths = runs.set_index("run")["path"]
    for i, row in tqdm(list(summary.iterrows()), desc="planner", leave=False):
        try:
            planner, thresholds[i] = planner_of(Path(paths[row["run"]]))
        except AnalysisError as exc:
            problems.append(f"{row['run']}: {exc}")
            continue
        lengths[i] = planner.path_length(row["start"], row["goal"])
    known = ~np.isnan(lengths)
    if known.any():
        terms = spl_terms(summary[known].reset_index(drop=True), lengths[known], thresholds[known])
        report.add(
            "Planner reference and SPL",
            note(
                "A* over free known voxels at the query depth, 26-connected, edges checked with the env's own "
                "collision test. SPL = mean S*l/max(p,l) (Anderson et al. 2018), l = planner length to the goal "
                "minus the distance threshold; planner_success bounds what is solvable."
            ),
            table(spl_table(terms, runs), "spl"),
            *(note(p) for p in sorted(set(problems))),
        )
    else:
        report.add("Planner reference and SPL", note("No map available."), *(note(p) for p in sorted(set(problems))))


def _transfer_section(
    report: Report, runset: RunSet, runs: pd.DataFrame, n_boot: int, planner_of: PlannerLookup
) -> None:
    """The transfer matrix (analysis.transfer), where some run was evaluated on another target."""
    if not any((Path(path) / TRANSFER_DIR).is_dir() for path in runs["path"]):
        return
    seeds = per_seed(evaluations(runs, runset.episodes), planner_of)
    matrix = transfer_matrix(transfer_table(seeds, runs, n_boot))
    report.add(
        "Transfer matrix",
        note(
            "Rows: the task and variant a policy trained on; columns: the target it was evaluated on "
            "(its own task: the run's evaluation; others: python -m octosweep.evaluate run_dir=RUN task=NAME, "
            "zero-shot). Each cell: success rate, SPL against the A* planner on the target map and collisions "
            "per episode, each the IQM over seeds with its bootstrap 95 % CI."
        ),
        table(matrix, "transfer"),
        *(note(p) for p in seeds.attrs["problems"]),
    )


def _study_section(report: Report, roots: Sequence[Path]) -> None:
    parts = []
    for root in roots:
        for png in sorted(p for d in STUDY_DIRS for p in (root / d).rglob("*.png")):
            parts.append(f"<h3>{html.escape(str(png.relative_to(root)))}</h3>" + image(png.read_bytes(), png.stem))
        for yml in sorted({p for d in ("", *STUDY_DIRS) for p in (root / d).glob(STUDY_RESULTS)}):
            parts.append(f"<h3>{html.escape(str(yml.relative_to(root)))}</h3><pre>{html.escape(yml.read_text())}</pre>")
    if parts:
        report.add("Optuna study", *parts)


def build_report(
    patterns: Sequence[str | Path],
    out: str | Path,
    by: Sequence[str] | None = None,
    n_boot: int = 2000,
    maps: bool = True,
    max_octree_plots: int = 24,
) -> Path:
    """Load the runs under ``patterns``, write ``out``/index.html and return its path."""
    roots = expand_roots(patterns)
    runset = load_runs(roots, progress_bar=True)
    if runset.runs.empty:
        raise AnalysisError(
            "no usable runs: "
            + "; ".join(f"{r}: {p}" for r, p in zip(runset.issues["run"], runset.issues["problem"], strict=True))
        )
    # Each root a configuration: its name joins the variant where two sweeps' labels would collide.
    runs = compare_variants(runset.runs, roots, by, runset.config_keys)
    report = Report(f"octosweep report: {', '.join(r.name or str(r) for r in roots)}")
    planner_of = planner_lookup()  # the SPL table and the transfer matrix build each map's graph once
    steps = [
        lambda: _summary_section(report, runset, runs, n_boot),
        lambda: _aggregates_sections(report, runset, runs, n_boot),
        lambda: _time_to_solve_section(report, runs),
        lambda: _metrics_section(report, runset, runs),
        *([lambda: _map_sections(report, runset, runs, max_octree_plots, planner_of)] if maps else []),
        *([lambda: _transfer_section(report, runset, runs, n_boot, planner_of)] if maps else []),
        lambda: _study_section(report, roots),
        # The reference tables last, folded: the page opens with the answer, not with every run.
        lambda: _runs_section(report, runset, runs),
        lambda: _configs_section(report, runset, runs),
    ]
    for step in tqdm(steps, desc="report"):
        step()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = out / "index.html"
    index.write_text(report.render())
    return index


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m analysis.report",
        description="Write one self-contained HTML report (figures embedded) of run or sweep directories.",
    )
    parser.add_argument(
        "paths",
        nargs="+",
        help="run directories, sweep directories or globs; several sweeps are compared, each a configuration",
    )
    parser.add_argument("--out", help="output folder (default: reports/<name of the first path>)")
    parser.add_argument(
        "--by",
        nargs="+",
        metavar="KEY",
        help="config keys that define a variant (default: agent/reward_type/observation_type/"
        "goal_frame where they differ, else every differing key but seeds)",
    )
    parser.add_argument("--bootstrap", type=int, default=2000, help="bootstrap resamples for the IQM CI")
    parser.add_argument("--no-maps", action="store_true", help="skip octree plots and the planner (no envs needed)")
    args = parser.parse_args(argv)
    out = args.out or str(Path("reports") / Path(args.paths[0].rstrip("/")).name)
    return run_command(lambda: build_report(args.paths, out, by=args.by, n_boot=args.bootstrap, maps=not args.no_maps))


if __name__ == "__main__":
    sys.exit(main())
