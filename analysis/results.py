"""``python -m analysis.results SWEEP --out docs/results``: a study's committed summary.

Where the HTML report (analysis.report) shows everything, this writes what goes into the
repository beside the code: a markdown page (README.md) naming the command and commit that
produced the runs, the final-success table by task cell and goal frame beside the thesis's
figure, a table of the evaluation metrics, and small PNGs: success curves, the per-step
metrics and one octree trajectory plot per cell and goal frame.

A *cell* is a task with the reward and observation types it was run with: the task alone
where all its runs share them (the rooms), "RandomDirection sparse/continuous" where they
vary. Lines within a cell are its *variants*: goal frames (thesis_repro), or, where all runs
of a cell share the goal frame and agent, whatever else varies in it besides the seed
("protocol.n_batches=8" in a budget study).
"""

from __future__ import annotations

import argparse
import sys
from datetime import datetime
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd
from tqdm import tqdm

from analysis.cli import run_command
from analysis.curves import plot_success_curves, success_curves
from analysis.env import make_eval_env
from analysis.figures import figure_png
from analysis.load import AnalysisError, as_text, load_runs, variant_keys
from analysis.metrics import aggregate_metrics, plot_step_metrics
from analysis.octree_plot import env_occupancy, plot_octree_episode
from analysis.prepare import evaluation_steps, first_episode, short_episodes
from analysis.stats import THESIS_FINAL_SUCCESS, format_time_to_solve_table, time_to_solve_table
from envs.options import GoalFrame, names
from octosweep.provenance import source_commit

GOAL_FRAMES = names(GoalFrame)
# The order of docs/environments.md, Tasks: easiest first.
TASK_ORDER = ("RandomDirection", "EmptyDeterministic", "EmptyRandomized", "WallBlind", "WallNear", "WallFar", "Office")
DPI = 60  # committed PNGs: readable, a few tens of kB each


def _keys_varying_within_cells(runs: pd.DataFrame, config_keys: Sequence[str]) -> list[str]:
    """The keys that tell a cell's runs apart, seeds aside: load.variant_keys within each
    cell (agent and goal frame where they vary, else the config keys that do)."""
    keys: dict[str, None] = {}
    for _, group in runs.groupby("cell", sort=False):
        keys.update(dict.fromkeys(variant_keys(group, config_keys)))
    return list(keys)


def with_cells(runs: pd.DataFrame, config_keys: Sequence[str] = ()) -> pd.DataFrame:
    """runs with ``cell`` (task, plus reward/observation where the task's runs differ in
    them) and ``variant`` (the goal frame's name, or "key=value, ..." of the keys that vary
    within a cell); ordered by TASK_ORDER, cell name, variant (goal frames in GOAL_FRAMES
    order, other values numerically where they are numbers), seed."""
    varied = runs.groupby("task")[["reward_type", "observation_type"]].nunique().max(axis=1) > 1
    cell = [
        f"{t} {r}/{o}" if varied[t] else t
        for t, r, o in zip(runs["task"], runs["reward_type"], runs["observation_type"], strict=True)
    ]
    runs = runs.assign(cell=cell)
    keys = _keys_varying_within_cells(runs, config_keys)
    if keys in ([], ["goal_frame"]):
        variant = runs["goal_frame"].astype(str)
        order = [runs["goal_frame"].map({f: i for i, f in enumerate(GOAL_FRAMES)}).fillna(len(GOAL_FRAMES))]
    else:
        variant = runs[keys].apply(as_text).apply(lambda row: ", ".join(f"{k}={v}" for k, v in row.items()), axis=1)
        order = [_sortable(runs[k]) for k in keys]
    rank = runs["task"].map({t: i for i, t in enumerate(TASK_ORDER)}).fillna(len(TASK_ORDER))
    by_variant = {f"_v{i}": o for i, o in enumerate(order)}
    out = runs.assign(variant=variant, _rank=rank, **by_variant)
    return (
        out.sort_values(["_rank", "cell", *by_variant, "seed"])
        .drop(columns=["_rank", *by_variant])
        .reset_index(drop=True)
    )


def task_groups(runs: pd.DataFrame) -> list[tuple[str, str, pd.Series]]:
    """The two parts of a study the page shows apart, as (file label, text label, which of
    ``runs``): the tasks of short episodes (the thesis's RandomDirection), then the rooms."""
    short = short_episodes(runs)
    return [("random_direction", "RandomDirection", short), ("rooms", "rooms", ~short)]


def _sortable(values: pd.Series) -> pd.Series:
    """Numbers as numbers (8 before 40), anything else by its text."""
    numbers = pd.to_numeric(values, errors="coerce")
    return numbers if numbers.notna().all() else values.astype(str).rank(method="dense")


def variant_title(runs: pd.DataFrame) -> str:
    """What a cell's lines are: "goal frame" where the variants are goal frames' names."""
    return "variant" if runs["variant"].str.contains("=").any() else "goal frame"


def variant_column(variant: str) -> str:
    return variant if "=" in variant else f"goal_frame={variant}"


def _pct_cell(values: pd.Series) -> str:
    """'median [q25, q75]' in percent, with the seed count when it is not the usual 5."""
    v = values.dropna().to_numpy(float)
    if v.size == 0:
        return "-"
    q25, med, q75 = np.quantile(v, [0.25, 0.5, 0.75]) * 100
    text = f"{med:.0f} [{q25:.0f}, {q75:.0f}]"
    return text if v.size == 5 else f"{text} (n={v.size})"


def success_markdown(runs: pd.DataFrame, column: str = "final_test_success", with_thesis: bool = True) -> pd.DataFrame:
    """One row per cell: the thesis's figure (``with_thesis``), then ``column`` of the
    complete runs per variant (in with_cells' order), as :func:`_pct_cell`."""
    done = runs[runs["status"] == "complete"]
    variants = list(dict.fromkeys(done["variant"]))
    rows = []
    for cell, group in done.groupby("cell", sort=False):
        row = {"task cell": cell}
        if with_thesis:
            row["thesis (2018)"] = THESIS_FINAL_SUCCESS.get(group["task"].iloc[0], (None, "not reported"))[1]
        for variant in variants:
            row[variant_column(variant)] = _pct_cell(group.loc[group["variant"] == variant, column])
        rows.append(row)
    return pd.DataFrame(rows)


def with_final_train_success(runs: pd.DataFrame, progress: pd.DataFrame) -> pd.DataFrame:
    """runs with ``final_train_success``: the last epoch's training episodes (exploration on)."""
    if "train_success" not in progress:
        return runs.assign(final_train_success=np.nan)
    last = progress.sort_values("epoch").groupby("run").tail(1).set_index("run")["train_success"]
    return runs.assign(final_train_success=runs["run"].map(last))


def evaluation_metrics(runs: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """Per cell and variant, over all evaluation episodes of its seeds: success, steps,
    collisions per episode, final distance, and the median cosine and magnitude ratio."""
    steps = evaluation_steps(runs, episodes, ["cell", "variant"])  # in runs' order (with_cells), the table's
    per_episode = steps.groupby(["cell", "variant", "run", "episode"], sort=False).agg(
        # The last step's: under fixed_horizon an episode that reached the goal and left it failed.
        success=("success", "last"),
        steps=("t", "size"),
        collisions=("collision", "sum"),
        final_distance=("distance", "last"),
        cosine=("cosine", "median"),
        magnitude=("magnitude", "median"),
    )
    table = (
        per_episode.groupby(["cell", "variant"], sort=False)
        .agg(
            episodes=("success", "size"),
            success=("success", "mean"),
            steps=("steps", "median"),
            collisions=("collisions", "mean"),
            final_distance=("final_distance", "median"),
            cosine=("cosine", "median"),
            magnitude=("magnitude", "median"),
        )
        .reset_index()
    )
    table["success"] = (100 * table["success"]).round().astype(int).astype(str) + " %"
    return table.rename(
        columns={
            "cell": "task cell",
            "variant": variant_title(runs),
            "steps": "median steps",
            "collisions": "collisions / episode",
            "final_distance": "median final distance [m]",
            "cosine": "median cosine",
            "magnitude": "median magnitude ratio",
        }
    )


def markdown_table(frame: pd.DataFrame) -> str:
    """A DataFrame as a GitHub markdown table (numbers to 3 significant digits)."""

    def fmt(x) -> str:
        if isinstance(x, (float, np.floating)):
            return f"{x:.0f}" if float(x).is_integer() else f"{x:.3g}"
        return str(x)

    lines = ["| " + " | ".join(frame.columns) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(fmt(x) for x in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in text).strip("_").lower()


def write_figures(
    runs: pd.DataFrame, progress: pd.DataFrame, episodes: pd.DataFrame, out: Path
) -> list[tuple[str, str]]:
    """Write the PNGs; returns (file name, caption) in page order."""
    figures: list[tuple[str, str]] = []
    lines = f"one line per {variant_title(runs)}"
    seeds = int(runs.groupby(["cell", "variant"]).size().max())

    def save(name: str, fig, caption: str) -> None:
        (out / name).write_bytes(figure_png(fig, dpi=DPI))
        figures.append((name, caption))

    curve_runs = runs.assign(task=runs["cell"])
    curves = success_curves(progress, curve_runs)
    for label, _, group in task_groups(runs):
        cells = list(dict.fromkeys(runs.loc[group, "cell"]))
        if cells:
            save(
                f"success_{label}.png",
                plot_success_curves(curves[curves["task"].isin(cells)], ncols=3),
                f"Test success per epoch, {label.replace('_', ' ')}: median over {seeds} seeds, IQR shaded, {lines}.",
            )

    with_eps = runs[runs["has_episodes"]]
    steps = evaluation_steps(with_eps, episodes, ["cell", "variant"])
    # Short episodes (RandomDirection's 2 steps) get no per-step or trajectory plots: the
    # success table says it all.
    long_eps = with_eps[~short_episodes(with_eps)]
    for cell in tqdm(list(dict.fromkeys(long_eps["cell"])), desc="metric plots", leave=False):
        save(
            f"metrics_{_slug(cell)}.png",
            plot_step_metrics(aggregate_metrics(steps[steps["cell"] == cell]), cell),
            f"{cell}: the thesis's four per-step metrics of the evaluation episodes, {lines}.",
        )

    # One octree plot per room cell and variant: the lowest seed's first evaluation episode.
    maps: dict[str, tuple] = {}  # cell -> (occupancy, max step): one map per cell, all frames share it
    firsts = long_eps.sort_values("seed").groupby(["cell", "variant"], sort=False).head(1)
    for _, run in tqdm(list(firsts.iterrows()), desc="octree plots", leave=False):
        if run["cell"] not in maps:
            env = make_eval_env(run["path"])
            maps[run["cell"]] = (env_occupancy(env), float(env.unwrapped.max_step_size))
        occupancy, max_step_size = maps[run["cell"]]
        first = first_episode(episodes, run["run"])
        title = f"{run['cell']}, {variant_column(run['variant'])}, seed {run['seed']}"
        save(
            f"octree_{_slug(run['cell'])}_{_slug(run['variant'])}.png",
            plot_octree_episode(occupancy, first, max_step_size, title=title),
            f"{title}: first evaluation episode (blue steps, red crosses collisions, green goal).",
        )
    return figures


def _budget(runs: pd.DataFrame) -> str:
    done = runs[runs["status"] == "complete"]

    def span(values: pd.Series, unit: str) -> str:
        low, high = int(values.min()), int(values.max())
        return f"{low:,} {unit}" if low == high else f"{low:,} to {high:,} {unit}"

    parts = []
    for _, label, which in task_groups(done):
        group = done[which]
        if len(group):
            parts.append(
                f"{label}: {span(group['epochs_done'], 'epochs')}, {span(group['updates'], 'updates')}, "
                f"{span(group['env_steps'], 'env steps')}"
            )
    return "; ".join(parts)


def _train_episodes(runs: pd.DataFrame) -> str:
    """Training episodes per epoch (cycles x rollouts per cycle), as the runs' configs set them."""
    if not {"cycles_per_epoch", "protocol.rollouts_per_cycle"} <= set(runs):
        return "all"
    per_epoch = (runs["cycles_per_epoch"] * runs["protocol.rollouts_per_cycle"]).dropna().astype(int).unique()
    return " or ".join(map(str, sorted(per_epoch))) or "all"


def _span(runs: pd.DataFrame) -> str:
    """Wall time from the first run's start to the last run's end, from result.json."""
    end = pd.to_datetime(runs["finished_at"], format="%Y-%m-%dT%H:%M:%S%z", errors="coerce")
    start = end - pd.to_timedelta(runs["wall_s"].astype(float), unit="s")
    if end.isna().all():
        return "unknown"
    minutes = (end.max() - start.min()).total_seconds() / 60
    return f"{minutes:.0f} min ({start.min():%Y-%m-%d %H:%M} to {end.max():%H:%M} UTC)"


def write_results(sweep: str | Path, out: str | Path, command: str, commit: str | None = None) -> Path:
    """Load the sweep, write ``out``/README.md and its PNGs; returns the page's path."""
    runset = load_runs([sweep], progress_bar=True)
    if runset.runs.empty:
        raise AnalysisError(f"no usable runs under {sweep}")
    runs = with_final_train_success(with_cells(runset.runs, runset.config_keys), runset.progress)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("*.png"):
        old.unlink()  # a figure the new runs do not make must not linger
    figures = write_figures(runs, runset.progress, runset.episodes, out)
    commits = sorted(set(runs["commit"].dropna())) if "commit" in runs else []
    ran_at = commit or (", ".join(commits) if commits else "not recorded")
    n_done = int((runs["status"] == "complete").sum())
    skipped = int((runset.issues["action"] == "run skipped").sum())
    page = [
        f"# Results: {Path(sweep).name}",
        "",
        "Generated by `python -m analysis.results`; do not edit by hand.",
        "",
        f"- Command: `{command}`",
        f"- Runs: {n_done} complete of {len(runs)} loaded; {skipped} run directories skipped (unfinished or "
        f"unreadable: `python -m analysis.report` lists them); code at commit {ran_at}.",
        f"- Wall time: {_span(runs)}.",
        f"- Budget per run: {_budget(runs)}.",
        f"- Page written {datetime.now().astimezone():%Y-%m-%d %H:%M %Z} at commit {source_commit() or 'unknown'}.",
        "",
        "## Final test success",
        "",
        "Test success of the last epoch (10 deterministic test episodes), "
        "median [25th, 75th percentile] over seeds, in %.",
        "",
        markdown_table(success_markdown(runs)),
        "",
        *time_to_solve_section(runs),
        "## Final training success",
        "",
        f"The same runs' training episodes of the last epoch ({_train_episodes(runs)} episodes, "
        "exploration on: random_eps and Gaussian "
        "noise_eps as configured). Where it is far above the test success, the deterministic policy fails where a "
        "noisy one gets through: see the collisions below.",
        "",
        markdown_table(success_markdown(runs, "final_train_success", with_thesis=False)),
        "",
        "## Evaluation episodes",
        "",
        *evaluation_section(runs[runs["has_episodes"]], runset.episodes),
        "## Figures",
        "",
    ]
    for name, caption in figures:
        page += [f"![{caption}]({name})", "", f"*{caption}*", ""]
    index = out / "README.md"
    index.write_text("\n".join(page))
    return index


def evaluation_section(evaluated: pd.DataFrame, episodes: pd.DataFrame) -> list[str]:
    """The page's evaluation-episodes table, or a line saying there were none."""
    if evaluated.empty:
        return ["None: the runs were not evaluated (`evaluate=false`).", ""]
    return [
        "After training: 100 episodes on the randomized tasks, 1 on the fixed ones, per seed, pooled over seeds. "
        "Cosine: between the action and the goal direction (1 = straight at it). Magnitude ratio: |action| over the "
        "goal offset clipped to the max step (1 = the optimal step in free space).",
        "",
        markdown_table(evaluation_metrics(evaluated, episodes)),
        "",
    ]


def time_to_solve_section(runs: pd.DataFrame) -> list[str]:
    """The page's time-to-solve table, where the runs record when they solved (none else)."""
    table = time_to_solve_table(runs)
    if table.empty:
        return []
    threshold = ", ".join(f"{t:g}" for t in sorted(table["threshold"].unique()))
    return [
        "## Time to solve",
        "",
        f"Until test success first held {threshold} (for the runs' `stop.patience` epochs): median [25th, 75th "
        "percentile] over seeds; a run never solved counts as slower than every solved one, and a quantile that "
        "falls on unsolved runs shows '-'. Wall and CPU seconds include the epochs' test rollouts; env steps are "
        "summed over MPI ranks.",
        "",
        markdown_table(format_time_to_solve_table(table)),
        "",
    ]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m analysis.results",
        description="Write a sweep's committed summary: README.md (tables) and small PNGs.",
    )
    parser.add_argument("sweep", help="the sweep directory (e.g. multirun/thesis_repro)")
    parser.add_argument("--out", default="docs/results", help="output folder (default: docs/results)")
    parser.add_argument("--command", default="make repro", help="the command that produced the sweep, for the page")
    parser.add_argument("--commit", help="the commit the runs ran at (default: the commits their result.json record)")
    args = parser.parse_args(argv)
    return run_command(lambda: write_results(args.sweep, args.out, args.command, args.commit))


if __name__ == "__main__":
    sys.exit(main())
