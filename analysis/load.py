"""Read run directories (docs/CONTRACTS.md, "The run directory") into tidy DataFrames.

A *root* is what the user names: a sweep directory, a single run directory or a glob.
Every run directory below a root becomes one row of ``RunSet.runs``; its id is its path
relative to that root (prefixed with the root's name when several roots are given, so ids
stay unique). Anything that cannot be read is listed in ``RunSet.issues`` and skipped:
a load never fails because of one bad run.
"""

from __future__ import annotations

import glob
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import pandas as pd
import yaml

from octosweep.config import cycles_per_epoch
from octosweep.config import flatten as flatten_config
from octosweep.identity import changes_since, read_identity
from octosweep.run_files import EPISODE_COLUMNS, SOLVED_FIELDS

# Files whose presence marks a directory as a run directory (any one suffices, so that a
# run killed before it wrote its config is still found and reported).
RUN_MARKERS = ("config.yaml", "progress.csv", "result.json", ".hydra")
PROGRESS_REQUIRED = ("epoch", "test_success")  # of PROGRESS_COLUMNS: what a curve needs
# Columns of episodes.parquet an analysis needs (dg_* are the agent's view, optional).
EPISODE_REQUIRED = tuple(c for c in EPISODE_COLUMNS if not c.startswith("dg_"))
# Short names for the config values a comparison is usually about, and the flattened
# config keys they are read from, first match wins (the suffix rule below is the fallback).
CANONICAL_KEYS: Mapping[str, tuple[str, ...]] = {
    "task_id": ("task.id", "eval.task", "eval.task_id", "env.id"),
    "task": ("task.name",),
    "agent": ("agent.name",),
    "reward_type": ("reward_type",),
    "observation_type": ("observation_type",),
    "goal_frame": ("goal_frame",),
    "seed": ("seed",),
}
# Env kwargs that may also sit deeper in the config (task.kwargs.reward_type).
_ENV_KWARGS = ("reward_type", "observation_type", "goal_frame")
# The thesis's RandomDirection variants put reward and observation into the id.
_VARIANT_ID = re.compile(r"(Sparse|Dense)(Discrete|Continuous)")


class AnalysisError(ValueError):
    """A mistake in what the user asked for (bad path, nothing to analyse): one-line message."""


@dataclass
class RunSet:
    """Everything loaded from a set of roots.

    runs: one row per run (index-free; column ``run`` is the id), flattened config columns
        (``task.name``, ``agent.actor_lr`` ...), the canonical columns of CANONICAL_KEYS
        (``task``, the figure panel, is task.name, else the id without namespace, version
        and RandomDirection's reward/observation words), the result.json fields and
        evaluation.json's as ``eval.*``.
    progress: one row per run and finished epoch (progress.csv plus ``run``).
    episodes: one row per run, evaluation episode and step (episodes.parquet plus ``run``).
    issues: one row per problem: run, path, problem, action ("run skipped" or
        "episodes ignored").
    config_keys: the flattened config keys of all runs, columns of ``runs`` (to compare configs).
    """

    runs: pd.DataFrame
    progress: pd.DataFrame
    episodes: pd.DataFrame
    issues: pd.DataFrame
    config_keys: list[str] = field(default_factory=list)


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mapping -> {"a.b.c": value}; lists become tuples so the values are hashable."""
    return flatten_config(tree, prefix, hashable=True)


def schema_defaults() -> dict[str, Any]:
    """octosweep's config keys with a default, flattened: what a run whose config.yaml lacks
    one (made before the key existed) ran with (octosweep.config.schema_defaults)."""
    from octosweep.config import schema_defaults as defaults

    return defaults(hashable=True)


def expand_roots(patterns: Sequence[str | Path]) -> list[Path]:
    """Expand globs; a pattern that matches nothing is a user error."""
    roots: list[Path] = []
    for pattern in patterns:
        matches = sorted(glob.glob(str(pattern))) if glob.has_magic(str(pattern)) else [str(pattern)]
        matches = [m for m in matches if Path(m).is_dir()]
        if not matches:
            raise AnalysisError(f"no directory matches {pattern!s}")
        roots.extend(Path(m) for m in matches)
    return roots


def find_run_dirs(root: Path) -> list[Path]:
    """Run directories at or below root, sorted; a run's own subfolders are not searched."""
    if _is_run_dir(root):
        return [root]
    found: list[Path] = []
    for child in sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")):
        found.extend(find_run_dirs(child))
    return found


def _is_run_dir(path: Path) -> bool:
    return any((path / marker).exists() for marker in RUN_MARKERS)


def _run_ids(roots: Sequence[Path]) -> list[tuple[str, Path]]:
    pairs = []
    for root in roots:
        for run_dir in find_run_dirs(root):
            rel = run_dir.relative_to(root).as_posix()
            run_id = root.resolve().name if rel == "." else rel
            if len(roots) > 1 and rel != ".":
                run_id = f"{root.resolve().name}/{rel}"
            pairs.append((run_id, run_dir))
    return pairs


def task_family(task_id: str) -> str:
    """'octree/RandomDirectionSparseContinuous-v0' -> 'RandomDirection' (the figure panel)."""
    name = task_id.split("/")[-1]
    name = re.sub(r"-v\d+$", "", name)
    return _VARIANT_ID.sub("", name)


def _canonical(flat: Mapping[str, Any]) -> dict[str, Any]:
    """The canonical columns from a flattened config (and evaluation.json's eval.* keys)."""
    out: dict[str, Any] = {}
    for name, candidates in CANONICAL_KEYS.items():
        value = next((flat[k] for k in candidates if flat.get(k) is not None), None)
        if value is None and name in _ENV_KWARGS:
            # Fallback: the shortest key ending in ".<name>" (e.g. task.kwargs.reward_type).
            suffixed = sorted((k for k in flat if k.endswith(f".{name}")), key=len)
            value = flat[suffixed[0]] if suffixed else None
        out[name] = value
    task_id = str(out["task_id"]) if out["task_id"] is not None else ""
    match = _VARIANT_ID.search(task_id)
    if match:
        out["reward_type"] = out["reward_type"] or match.group(1).lower()
        out["observation_type"] = out["observation_type"] or match.group(2).lower()
    if out["task"] is None and task_id:
        out["task"] = task_family(task_id)
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    with path.open() as f:
        data = yaml.safe_load(f)
    if not isinstance(data, dict):
        raise ValueError("not a mapping")
    return data


def _read_json(path: Path) -> dict[str, Any]:
    with path.open() as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError("not an object")
    return data


def _missing(frame: pd.DataFrame, required: Iterable[str]) -> list[str]:
    return [c for c in required if c not in frame.columns]


class _Skip(Exception):
    """Internal: this run cannot be used; the message says why."""


def _load_one(
    run_id: str, run_dir: Path, compose_cache: dict | None = None
) -> tuple[dict[str, Any], list[str], pd.DataFrame, pd.DataFrame | None, list[tuple[str, str]]]:
    """One run -> (row, its config keys, progress, episodes or None, [(problem, action)]).

    Raises _Skip for a run that cannot be used at all, a stale one included: one whose
    recorded identity differs from what its overrides compose to today (octosweep.identity).
    """
    result_path = run_dir / "result.json"
    if not result_path.exists():
        raise _Skip("no result.json (running, killed or failed)")
    try:
        result = _read_json(result_path)
    except (OSError, ValueError) as exc:
        raise _Skip(f"result.json unreadable: {exc}") from None
    config_path = next((p for p in (run_dir / "config.yaml", run_dir / ".hydra" / "config.yaml") if p.exists()), None)
    if config_path is None:
        raise _Skip("no config.yaml")
    try:
        config = flatten(_read_yaml(config_path))
        config |= {key: value for key, value in schema_defaults().items() if key not in config}
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise _Skip(f"config.yaml unreadable: {str(exc).splitlines()[0]}") from None
    try:
        progress = pd.read_csv(run_dir / "progress.csv")
    except (OSError, ValueError) as exc:
        raise _Skip(f"progress.csv unreadable: {str(exc).splitlines()[0]}") from None
    if missing := _missing(progress, PROGRESS_REQUIRED):
        raise _Skip(f"progress.csv lacks {', '.join(missing)}")

    problems: list[tuple[str, str]] = []
    try:
        changes = changes_since(run_dir, compose_cache)
    except ValueError as exc:
        changes = None
        problems.append((f"not checked against today's config: {exc}", "kept"))
    if changes:
        raise _Skip(
            f"stale: its config or packages have changed since it ran ({'; '.join(map(str, changes))}); "
            "rerun it with resume.on_config_change=restart"
        )
    kept = (read_identity(run_dir) or (None, False))[0]
    if kept is not None and kept.kept_changes:
        shown = "; ".join(f"{c['key']}: {c['recorded']} -> {c['now']}" for k in kept.kept_changes for c in k["changes"])
        problems.append((f"went on under a changed config (resume.on_config_change=keep: {shown})", "kept"))
    evaluation: dict[str, Any] = {}
    if (run_dir / "evaluation.json").exists():
        try:
            evaluation = flatten(_read_json(run_dir / "evaluation.json"), "eval.")
        except (OSError, ValueError) as exc:
            problems.append((f"evaluation.json unreadable: {exc}", "episodes ignored"))
    episodes = None
    if (run_dir / "episodes.parquet").exists() and not problems:
        try:
            episodes = pd.read_parquet(run_dir / "episodes.parquet")
        except (OSError, ValueError) as exc:
            problems.append((f"episodes.parquet unreadable: {str(exc).splitlines()[0]}", "episodes ignored"))
        else:
            if missing := _missing(episodes, EPISODE_REQUIRED):
                problems.append((f"episodes.parquet lacks {', '.join(missing)}", "episodes ignored"))
                episodes = None

    row: dict[str, Any] = {"run": run_id, "path": str(run_dir)}
    row.update(_canonical({**config, **evaluation}))
    if row["seed"] is None:
        row["seed"] = result.get("seed")
    solved = result.get("solved") or {}  # absent: a run from before runs recorded it
    row.update(
        {
            **{name: result.get(name) for name in RESULT_COLUMNS},
            "objective": (result.get("objective") or {}).get("value"),
            "objective_name": (result.get("objective") or {}).get("name"),
            # When test success first held the solve threshold (null costs: never).
            **{f"solved_{name}": solved.get(name) for name in SOLVED_COLUMNS},
            "epochs_done": len(progress),  # one row per finished epoch
            # n_cycles, or what protocol.epoch_updates makes of it.
            "cycles_per_epoch": cycles_per_epoch(
                {key: config.get(f"protocol.{key}") for key in ("n_cycles", "n_batches", "epoch_updates")}
            ),
            "has_episodes": episodes is not None,
        }
    )
    row.update(evaluation)
    row.update({k: v for k, v in config.items() if k not in row})
    return row, list(config), progress, episodes, problems


def load_runs(patterns: Sequence[str | Path], progress_bar: bool = False) -> RunSet:
    """Load every run directory found under the given roots (directories or globs)."""
    from tqdm import tqdm

    roots = expand_roots(patterns)
    pairs = _run_ids(roots)
    if not pairs:
        raise AnalysisError(f"no run directories under {', '.join(map(str, roots))}")
    rows, progresses, episodes, issues = [], [], [], []
    config_keys: dict[str, None] = {}
    compose_cache: dict = {}
    for run_id, run_dir in tqdm(pairs, desc="loading runs", disable=not progress_bar):
        try:
            row, keys, progress, eps, problems = _load_one(run_id, run_dir, compose_cache)
        except _Skip as skip:
            issues.append({"run": run_id, "path": str(run_dir), "problem": str(skip), "action": "run skipped"})
            continue
        issues.extend({"run": run_id, "path": str(run_dir), "problem": p, "action": a} for p, a in problems)
        rows.append(row)
        progresses.append(progress.assign(run=run_id))
        if eps is not None:
            episodes.append(eps.assign(run=run_id))
        config_keys.update(dict.fromkeys(keys))
    runs = pd.DataFrame(rows, columns=None if rows else list(_NON_CONFIG))
    return RunSet(
        runs=runs,
        progress=pd.concat(progresses, ignore_index=True)
        if progresses
        else pd.DataFrame(columns=["run", *PROGRESS_REQUIRED]),
        episodes=pd.concat(episodes, ignore_index=True)
        if episodes
        else pd.DataFrame(columns=["run", *EPISODE_REQUIRED]),
        issues=pd.DataFrame(issues, columns=["run", "path", "problem", "action"]),
        config_keys=list(config_keys),
    )


# result.json's fields (octosweep.run_files.RunResult) that become columns of `runs` as
# they are (``epochs`` and ``seed`` also name config keys; ``objective`` is split in two).
RESULT_COLUMNS = ("status", "final_test_success", "best_test_success", "wall_s", "finished_at", "env_steps",
                  "updates", "commit", "stop_reason")  # fmt: skip
SOLVED_COLUMNS = tuple(name for name in SOLVED_FIELDS if name != "patience")
# The columns of `runs` besides config and eval.* values (those of an empty load).
_NON_CONFIG = (
    "run",
    "path",
    *CANONICAL_KEYS,
    *RESULT_COLUMNS,
    "objective",
    "objective_name",
    *(f"solved_{name}" for name in SOLVED_COLUMNS),
    "epochs_done",
    "cycles_per_epoch",
    "has_episodes",
)


# What usually distinguishes the lines of a comparison (docs/environments.md, Metrics: reward x observation,
# goal frame or agent), in label order.
VARIANT_KEYS = ("agent", "reward_type", "observation_type", "goal_frame", "protocol.episode_end")
# Config keys that differ between runs without making them different experiments (the
# keys conf/config.yaml keeps out of run directory names, too). A map's seed is no such key:
# the buildings a policy trained on (task.kwargs.map.seed) are its training distribution.
_NOT_A_VARIANT = re.compile(
    r"^(seed$|trial\.|hydra\.|run_dir|output_dir|mpi\.|resume\.|progress_bar$|logger$|torch_threads$|name$|transfer)"
)


def differing_keys(runs: pd.DataFrame, keys: Sequence[str]) -> list[str]:
    """The keys among ``keys`` whose values are not all equal across ``runs``."""
    # A key that one run's config has as null and another's lacks (a key since removed) is
    # the same null in both.
    return [k for k in keys if k in runs.columns and as_text(runs[k]).nunique() > 1]


def as_text(values: pd.Series) -> pd.Series:
    """Config values as a user writes them in an override: a missing one is ``null``."""
    # map(str), not astype(str): pandas 3's string dtype turns None back into a missing value,
    # which nunique skips, so a key null in some runs and set in others would not differ.
    return values.astype(object).where(values.notna(), "null").map(str)


def variant_keys(runs: pd.DataFrame, config_keys: Sequence[str] = ()) -> list[str]:
    """The keys that define a variant: the VARIANT_KEYS that differ between runs, and the
    config keys that still differ between runs of one task that agree on those (a preset
    beside the same preset with overrides: two configurations, not one; with no VARIANT_KEY
    differing, a sweep over hyperparameters). A key that differs only from task to task (a
    preset's values for one task, conf/tuned/) makes no variant. Seeds excluded."""
    others = [k for k in config_keys if not _NOT_A_VARIANT.search(k)]
    keys = differing_keys(runs, VARIANT_KEYS)
    others = [k for k in others if k not in keys]
    within = [*keys, "task"] if "task" in runs.columns else keys
    if not within:
        return differing_keys(runs, others)
    split: dict[str, None] = {}
    for _, group in runs.groupby(within, sort=False, dropna=False):
        split.update(dict.fromkeys(differing_keys(group, others)))
    return [*keys, *(k for k in others if k in split)]


def assign_variants(
    runs: pd.DataFrame, by: Sequence[str] | None = None, config_keys: Sequence[str] = ()
) -> pd.DataFrame:
    """runs with a ``variant`` column: the values of ``by`` (default: variant_keys) joined by
    ' / ', and " +tuned" where a conf/tuned/ file applied to some of the variant's runs (the
    ``tuned`` column names it per run)."""
    keys = list(by) if by is not None else variant_keys(runs, config_keys)
    if unknown := [k for k in keys if k not in runs.columns]:
        raise AnalysisError(f"unknown variant key(s): {', '.join(unknown)}")
    labels = runs[keys].apply(as_text).agg(" / ".join, axis=1) if keys else pd.Series("all", index=runs.index)
    if "tuned" in runs.columns:  # a preset with a conf/tuned/ file for some of its tasks says so
        tuned = set(labels[runs["tuned"].notna()])
        labels = labels.where(~labels.isin(tuned), labels + " +tuned")
    return runs.assign(variant=labels)
