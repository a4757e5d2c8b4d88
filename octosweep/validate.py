"""``python -m octosweep.validate SWEEP_DIR [--out DIR]``: the held-out half of a search's protocol.

A search tunes on its tuning seeds (``hydra.sweeper.seed_base`` ...); this runs its
*incumbent*, the params of the study's best trial, on the preset's test seeds
(``hydra.sweeper.validation.test_seeds``, disjoint from those) on every task variant
(``hydra.sweeper.variants``), beside the baselines the preset names
(``validation.baselines``, e.g. ``her_ddpg: [agent=her_ddpg]``), then writes a results page
(analysis/validation.py: README.md, validation.png and runs.csv in SWEEP_DIR/validation/).
``hydra.sweeper.validation.at_end=true`` has the sweeper do the same when the study ends.

The runs are ordinary runs of the app, one grid per configuration (and variant, where the
variants are not one key's values)::

    python -m octosweep -m <the search's fixed overrides> <the configuration's> \\
        <validation.overrides> task=a,b seed=0,1,... hydra/sweeper=grid hydra/launcher=local \\
        hydra.sweep.dir=<its dir>

so the same command again skips finished runs (a grid whose runs have all finished is not
started at all) and resumes killed ones. The search's fixed overrides are its sweep's
``hydra.overrides.task`` (SWEEP_DIR/multirun.yaml) less the searched keys and the seed;
``hydra/sweeper=grid`` is Hydra's basic sweeper that takes (and ignores) the Optuna
settings a search preset sets. The incumbent's runs go to SWEEP_DIR's sibling <sweep>_incumbent/ (a report of the
sweep reads its trials alone),
the baselines' to ``validation.baselines_dir`` (default: the sweep dir's sibling
``<study_name>_baselines``), so that repeats of a search share them: a run's identity keeps
another config's run out of its directory.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import subprocess
import sys
from collections import deque
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Sequence

from omegaconf import DictConfig, OmegaConf

from octosweep.config import CONF_DIR, run_dir_name

INCUMBENT = "incumbent"
# A line of the launcher's log about one job ("#3 COMPLETED in 31 s (...)"), or its plan.
_LAUNCHER_LINE = re.compile(r"\]\s((?:#\d+ [A-Z]+ in \d+ s)|(?:launching \d+ jobs.*))")

Echo = Callable[[str], None]


class ValidationError(ValueError):
    """A validation that cannot run as asked (not a sweep dir, no test seeds, no complete
    trial, ...): one line."""


class RunsMissing(ValidationError):
    """Validation runs that ended without a result: the page was written without them."""


@dataclass
class Configuration:
    """The incumbent or a baseline: its name, the overrides that make it, where its runs go."""

    name: str
    overrides: list[str]
    sweep_dir: Path


@dataclass(frozen=True)
class Job:
    """One validation run: its configuration, variant ("" where the search has none), seed,
    its overrides as Hydra's grid passes them to the job, and its run directory's name."""

    configuration: str
    variant: str
    seed: int
    overrides: tuple[str, ...]
    dir_name: str


@dataclass
class Plan:
    """What a validation runs, read from a sweep dir (:func:`read_plan`)."""

    sweep_dir: Path
    cwd: Path  # where the search ran: relative paths of its overrides are relative to it
    study_name: str
    direction: str
    incumbent: dict[str, Any]  # number, value, params
    trials: dict[str, int]  # the study's trials by state
    wall_s: float  # seconds in which some trial of the study ran (octosweep.trial.trials_wall_s)
    tuning_seeds: list[int]
    test_seeds: list[int]
    variants: list[str]
    fixed: list[str]  # the search's fixed overrides, less the searched keys and the seed
    searched: list[str]  # the searched params' names
    extra: list[str]  # validation.overrides
    configurations: list[Configuration]
    launcher: str
    max_parallel: int | None
    search_command: list[str]
    exclude_keys: list[str] = field(default_factory=list)
    item_sep: str = ","
    kv_sep: str = "="

    def jobs(self, configuration: Configuration) -> list[Job]:
        """The configuration's runs: every variant on every test seed."""
        jobs = []
        for variant in self.variants or [""]:
            for seed in self.test_seeds:
                lines = merged(self.fixed, configuration.overrides, self.extra, variant.split(), [f"seed={seed}"])
                jobs.append(Job(configuration.name, variant, seed, tuple(lines), self.dir_name(lines)))
        return jobs

    def dir_name(self, lines: Sequence[str]) -> str:
        """The run directory's name Hydra gives a job of these overrides (conf/config.yaml's
        ``hydra.sweep.subdir``: ``${task.name}/`` and this)."""
        from hydra._internal.config_loader_impl import get_overrides_dirname
        from hydra.core.override_parser.overrides_parser import OverridesParser

        app = [line for line in lines if not _is_hydra_key(override_key(line))]
        overrides = OverridesParser.create().parse_overrides(app)
        return run_dir_name(get_overrides_dirname(overrides, list(self.exclude_keys), self.item_sep, self.kv_sep))

    def grids(self, configuration: Configuration) -> list[list[str]]:
        """The app's arguments (after ``-m``) of each grid that runs the configuration: one for
        all variants where they are values of one key, else one per variant."""
        seeds = f"seed={','.join(map(str, self.test_seeds))}"
        base = merged(self.fixed, configuration.overrides, self.extra)
        single = [v.split() for v in self.variants]
        keys = {override_key(v[0]) for v in single if len(v) == 1}
        if self.variants and all(len(v) == 1 for v in single) and len(keys) == 1 and "," not in "".join(self.variants):
            key = keys.pop()
            values = [v[0].split("=", 1)[1] for v in single]
            lines = [line for line in merged(base, single[0]) if override_key(line) != key]
            grids = [[*lines, f"{single[0][0].split('=', 1)[0]}={','.join(values)}", seeds]]
        else:
            grids = [[*merged(base, variant), seeds] for variant in (single or [[]])]
        return [[*grid, *self.hydra_args(configuration)] for grid in grids]

    def hydra_args(self, configuration: Configuration) -> list[str]:
        launcher = self.launcher
        if launcher == "local" and not (CONF_DIR / "hydra" / "launcher" / "local.yaml").exists():
            launcher = "mpi"  # local is conf/'s alias of the registered mpi launcher
        args = ["hydra/sweeper=grid", f"hydra/launcher={launcher}"]
        if self.max_parallel is not None:
            args.append(f"hydra.launcher.max_parallel={self.max_parallel}")
        return [*args, f"hydra.sweep.dir={_quoted(self.shown(configuration.sweep_dir))}"]

    def command(self, grid: Sequence[str]) -> list[str]:
        """The command line that runs a grid (see :meth:`grids`), from :attr:`cwd`."""
        return [self.python(), "-m", "octosweep", "-m", *grid]

    def python(self) -> str:
        return self.shown(Path(sys.executable)) if Path(sys.executable).is_relative_to(self.cwd) else "python"

    def shown(self, path: Path) -> str:
        """``path`` relative to the search's cwd where it lies below it, else absolute."""
        path = path.absolute()
        return str(path.relative_to(self.cwd)) if path.is_relative_to(self.cwd) else str(path)


def override_key(override: str) -> str:
    """``+a.b=1`` -> ``a.b``."""
    return override.split("=", 1)[0].lstrip("+~")


def _is_hydra_key(key: str) -> bool:
    return key == "hydra" or key.startswith(("hydra.", "hydra/"))


def _quoted(value: str) -> str:
    """``value`` as one Hydra override value (paths hold ``=`` and ``,``)."""
    if "'" in value:
        raise ValidationError(f"cannot pass a path with a quote to Hydra: {value}")
    return f"'{value}'" if re.search(r"[^\w./-]", value) else value


def merged(*groups: Sequence[str]) -> list[str]:
    """The overrides of ``groups`` in order, as Hydra's grid passes them to a job
    (``key=value`` re-written from the parse), a later one of the same key replacing an
    earlier one. A sweep (``a=1,2``) is a mistake here: one run, one value."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    lines: dict[str, str] = {}
    for override in (o for group in groups for o in group):
        try:
            parsed = OverridesParser.create().parse_override(override)
        except HydraException as error:
            raise ValidationError(f"bad override {override!r}: {str(error).splitlines()[0]}") from None
        if parsed.is_sweep_override():
            raise ValidationError(f"{override!r} is a sweep: a validation run takes one value per key")
        key = parsed.get_key_element()
        lines.pop(override_key(key), None)
        lines[override_key(key)] = f"{key}={parsed.get_value_element_as_str()}"
    return list(lines.values())


def _select(cfg: DictConfig, key: str, resolve: bool = True) -> Any:
    node = OmegaConf.select(cfg, key, throw_on_missing=False)
    if isinstance(node, DictConfig) or OmegaConf.is_list(node):
        return OmegaConf.to_container(node, resolve=resolve)
    return node


def read_plan(sweep_dir: str | Path, baselines_dir: str | Path | None = None, max_parallel: int | None = None) -> Plan:
    """The validation of the search in ``sweep_dir`` (its multirun.yaml and study)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from hydra_plugins.octosweep_optuna_sweeper._impl import SweeperSettingError, check_test_seeds
    from hydra_plugins.octosweep_optuna_sweeper._search_space import format_value, parse_search_space

    sweep = Path(sweep_dir).absolute()
    if not (sweep / "multirun.yaml").is_file():
        raise ValidationError(
            f"{sweep_dir} has no multirun.yaml: not a sweep dir (Hydra writes it when a sweep starts)"
        )
    cfg = OmegaConf.load(sweep / "multirun.yaml")
    assert isinstance(cfg, DictConfig)
    if _select(cfg, "hydra.sweeper.study_name") is None:
        raise ValidationError(f"{sweep_dir} is not an Optuna search's sweep dir (hydra.sweeper has no study_name)")
    settings = _select(cfg, "hydra.sweeper.validation") or {}
    test_seeds = [int(s) for s in settings.get("test_seeds") or []]
    if not test_seeds:
        raise ValidationError(f"{sweep_dir}: no test seeds; set hydra.sweeper.validation.test_seeds in the search")
    seed_base, per_trial = (
        int(_select(cfg, "hydra.sweeper.seed_base")),
        int(_select(cfg, "hydra.sweeper.seeds_per_trial")),
    )
    tuning_seeds = list(range(seed_base, seed_base + per_trial))
    try:
        check_test_seeds(test_seeds, tuning_seeds)
    except SweeperSettingError as error:
        raise ValidationError(str(error)) from None
    if max_parallel is not None and max_parallel < 1:
        raise ValidationError(f"--max-parallel must be at least 1, got {max_parallel}")

    ran_in = Path(str(_select(cfg, "hydra.runtime.cwd") or "."))
    cwd = ran_in if ran_in.is_dir() else Path.cwd()
    task_overrides = [str(o) for o in _select(cfg, "hydra.overrides.task", resolve=False) or []]
    hydra_overrides = [str(o) for o in _select(cfg, "hydra.overrides.hydra", resolve=False) or []]
    space = parse_search_space(OverridesParser.create(), _select(cfg, "hydra.sweeper.params") or {}, task_overrides)
    fixed = [o for o in space.fixed if override_key(o) not in space.keys and override_key(o) != "seed"]

    study_name = str(_select(cfg, "hydra.sweeper.study_name"))
    url = _select(cfg, "hydra.sweeper.storage")
    incumbent, trials, wall_s = _incumbent(sweep, study_name, None if url is None else str(url))
    params = incumbent["params"]
    best = [f"{space.keys.get(name, name)}={format_value(value)}" for name, value in params.items()]
    baselines = settings.get("baselines") or {}
    if INCUMBENT in baselines:
        raise ValidationError(f"hydra.sweeper.validation.baselines: {INCUMBENT!r} names the incumbent; rename it")
    if baselines_dir is None:
        baselines_dir = settings.get("baselines_dir") or sweep.parent / f"{study_name}_baselines"
    shared = Path(baselines_dir) if Path(baselines_dir).is_absolute() else cwd / baselines_dir
    configurations = [Configuration(INCUMBENT, best, sweep.parent / f"{sweep.name}_incumbent")]
    configurations += [Configuration(str(name), [str(o) for o in o_], shared) for name, o_ in baselines.items()]
    naming = _select(cfg, "hydra.job.config.override_dirname") or {}
    plan = Plan(
        sweep_dir=sweep,
        cwd=cwd.absolute(),
        study_name=study_name,
        direction=str(_select(cfg, "hydra.sweeper.direction")),
        incumbent=incumbent,
        trials=trials,
        wall_s=wall_s,
        tuning_seeds=tuning_seeds,
        test_seeds=test_seeds,
        variants=[str(v) for v in _select(cfg, "hydra.sweeper.variants") or []],
        fixed=fixed,
        searched=list(space.keys),
        extra=[str(o) for o in settings.get("overrides") or []],
        configurations=configurations,
        launcher=str(settings.get("launcher") or "local"),
        max_parallel=max_parallel if max_parallel is not None else settings.get("max_parallel"),
        search_command=[
            "python",
            "-m",
            "octosweep",
            "-m",
            *task_overrides,
            *(o for o in hydra_overrides if o != "hydra.mode=MULTIRUN"),
        ],
        exclude_keys=[str(k) for k in naming.get("exclude_keys") or []],
        item_sep=str(naming.get("item_sep", ",")),
        kv_sep=str(naming.get("kv_sep", "=")),
    )
    for configuration in configurations:
        plan.jobs(configuration)  # a bad override fails here, before anything runs
    return plan


def _incumbent(sweep: Path, study_name: str, url: str | None) -> tuple[dict[str, Any], dict[str, int], float]:
    """The study's best trial (number, value, params), its trials by state and the wall
    seconds they ran in."""
    import optuna

    from octosweep.storage import normalized, open_storage
    from octosweep.trial import trials_wall_s

    if url is None:
        if not (sweep / "optuna.db").is_file():
            raise ValidationError(f"{sweep} has no optuna.db: the study is kept elsewhere or was never started")
        url = f"sqlite:///{sweep / 'optuna.db'}"
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    storage = open_storage(normalized(url), "hydra.sweeper.storage")
    try:
        study = optuna.load_study(study_name=study_name, storage=storage)
    except KeyError:
        raise ValidationError(f"no study {study_name!r} in {url}") from None
    trials = study.get_trials(deepcopy=False)
    counts = {state.name.lower(): sum(t.state == state for t in trials) for state in optuna.trial.TrialState}
    if not counts["complete"]:
        raise ValidationError(f"study {study_name!r} has no complete trial yet: nothing to validate")
    best = study.best_trial
    wall_s = trials_wall_s(trials, datetime.now())  # Optuna's times are naive local ones
    return {"number": best.number, "value": best.value, "params": dict(best.params)}, counts, wall_s


def locate(plan: Plan) -> list[tuple[Job, Path | None]]:
    """Every validation job and its run directory (None: not there yet)."""
    found = []
    for configuration in plan.configurations:
        tasks = [p for p in configuration.sweep_dir.iterdir() if p.is_dir()] if configuration.sweep_dir.is_dir() else []
        for job in plan.jobs(configuration):
            dirs = [p / job.dir_name for p in tasks if (p / job.dir_name).is_dir()]
            found.append((job, dirs[0] if len(dirs) == 1 else None))
    return found


def run_missing(plan: Plan, echo: Echo = print) -> None:
    """Start the grids of every configuration with a run that has not finished."""
    located = locate(plan)
    for configuration in plan.configurations:
        mine = [run_dir for job, run_dir in located if job.configuration == configuration.name]
        done = sum(run_dir is not None and (run_dir / "result.json").is_file() for run_dir in mine)
        where = plan.shown(configuration.sweep_dir)
        if done == len(mine):
            echo(f"{configuration.name}: all {done} runs finished in {where}; none started")
            continue
        echo(f"{configuration.name}: {len(mine) - done} of {len(mine)} runs to go in {where}")
        for grid in plan.grids(configuration):
            command = plan.command(grid)
            echo(f"  {shlex.join(command)}")
            code = _run_grid([sys.executable, *command[1:]], plan.cwd, echo)
            if code != 0:
                echo(f"  the grid exited with {code}; the page names the runs it left without a result")


def _run_grid(command: list[str], cwd: Path, echo: Echo) -> int:
    """Run one grid, echoing the launcher's line per job; the output's tail on failure."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    tail: deque[str] = deque(maxlen=15)
    with subprocess.Popen(
        command, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    ) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            tail.append(line.rstrip())
            if match := _LAUNCHER_LINE.search(line):
                echo(f"  {match.group(1)}")
        code = proc.wait()
    if code != 0:
        for line in tail:
            echo(f"  | {line}")
    return code


def validate_sweep(
    sweep_dir: str | Path,
    out: str | Path | None = None,
    baselines_dir: str | Path | None = None,
    max_parallel: int | None = None,
    run: bool = True,
    echo: Echo = print,
) -> Path:
    """Run what the validation of ``sweep_dir`` lacks (unless ``run`` is false) and write its
    page to ``out`` (default SWEEP_DIR/validation); returns the page's path. Raises
    :class:`RunsMissing` after writing the page when runs have no result."""
    from analysis.validation import write_page

    plan = read_plan(sweep_dir, baselines_dir, max_parallel)
    trial, others = plan.incumbent, ", ".join(c.name for c in plan.configurations[1:]) or "no baseline"
    echo(
        f"validating trial {trial['number']} of study {plan.study_name!r} (value {trial['value']:.6g}) "
        f"on test seeds {', '.join(map(str, plan.test_seeds))} beside {others}"
    )
    if run:
        run_missing(plan, echo)
    target = Path(out) if out is not None else plan.sweep_dir / "validation"
    page, missing = write_page(plan, locate(plan), target)
    if missing:
        raise RunsMissing(
            f"{missing} validation run(s) have no result (failed or killed: see their .launcher/output.log); "
            f"{page} leaves them out; the same command again starts them (a killed run resumes)"
        )
    return page


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m octosweep.validate",
        description="Run a search's incumbent (its best trial's params) on the test seeds beside its baselines, "
        "on every task, and write the results page (README.md, validation.png, runs.csv). Settings: the "
        "search's hydra.sweeper.validation (test_seeds, baselines, overrides, baselines_dir).",
    )
    parser.add_argument("sweep_dir", help="the search's sweep dir (e.g. multirun/tune_quick)")
    parser.add_argument("--out", help="the page's folder (default: SWEEP_DIR/validation)")
    parser.add_argument(
        "--baselines-dir", help="where the baselines' runs live (default: validation.baselines_dir, else SWEEP_DIR's "
        "sibling <study_name>_baselines)"
    )  # fmt: skip
    parser.add_argument(
        "--max-parallel", type=int, help="runs at once (default: validation.max_parallel, else the launcher's)"
    )
    parser.add_argument("--no-run", action="store_true", help="start no run: write the page from the runs there are")
    args = parser.parse_args(argv)
    try:
        page = validate_sweep(args.sweep_dir, args.out, args.baselines_dir, args.max_parallel, run=not args.no_run)
    except RunsMissing as error:
        print(f"octosweep.validate: {error}", file=sys.stderr)
        return 1
    except (ValueError, OSError) as error:  # ours, the analysis's, the storage's: one line each
        message = str(error).splitlines()[0] if str(error) else repr(error)
        print(f"octosweep.validate: error: {message}", file=sys.stderr)
        return 2
    print(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
