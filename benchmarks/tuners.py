"""Tuners at one budget: each tuner searches the same preset ``--repeats`` times (sampler seeds
0, 1, ...) within the preset's CPU budget (``hydra.sweeper.max_cpu_s``), each incumbent is
validated on the same test seeds beside the same baselines, and a page compares them
(analysis/tuners.py).

    python -m benchmarks.tuners                       # solve_cheap: random, tpe, tpe_hyperband, zoo x 3
    python -m benchmarks.tuners --tuners random tpe --repeats 2 --page docs/results/tuners

A tuner is a sampler and a pruner (TUNERS); ``zoo`` is rl-baselines3-zoo's ``--optimize``:
TPE and a median pruner, one run per task and trial. The searches and validations are
ordinary commands of the app (printed as they start), so the same command again resumes a
killed study or validation and skips what is done; the baselines' runs are made once
(``--root``/baselines) and shared by every search.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Sequence

from analysis.tuners import Search, write_page

# name -> the sweeper overrides that make the preset's search that tuner.
TUNERS: dict[str, list[str]] = {
    "random": ["hydra.sweeper.sampler.name=random", "hydra.sweeper.pruner.name=none"],
    "tpe": ["hydra.sweeper.sampler.name=tpe", "hydra.sweeper.pruner.name=none"],
    # The preset's own: TPE proposing, Hyperband cutting on CPU seconds.
    "tpe_hyperband": ["hydra.sweeper.sampler.name=tpe", "hydra.sweeper.pruner.name=hyperband"],
    # rl-baselines3-zoo's `--optimize` (rl_zoo3/exp_manager.py): TPE after 10 random trials,
    # a median pruner from the 10th trial on, warm-up a third of a run (its n_evaluations // 3;
    # here 6 of solve_cheap's 20 steps of 5 CPU s), one seed a trial. Its TPE is multivariate,
    # which this sweeper does not offer.
    "zoo": [
        "hydra.sweeper.sampler.name=tpe",
        "hydra.sweeper.sampler.n_startup_trials=10",
        "hydra.sweeper.pruner.name=median",
        "hydra.sweeper.pruner.n_startup_trials=10",
        "hydra.sweeper.pruner.n_warmup_steps=6",
        "hydra.sweeper.seeds_per_trial=1",
        "hydra.sweeper.sampler.prior_width=null",  # its draws are uniform
        "hydra.sweeper.sampler.prior_choice=null",
    ],
}
DEFAULT_TUNERS = ("random", "tpe", "tpe_hyperband", "zoo")
# --smoke: the wiring on a budget of seconds (two tuners, one repeat, one test seed, tiny runs).
SMOKE = ["hydra.sweeper.n_trials=2", "epochs=1", "protocol.n_cycles=1", "protocol.n_batches=2",
         "protocol.batch_size=16", "protocol.n_test_rollouts=2", "agent.hidden_size=16",
         "agent.buffer_size=5000", "task.eval_episodes=2"]  # fmt: skip


def search_command(search: str, tuner: str, repeat: int, sweep_dir: Path, test_seeds: Sequence[int],
                   baselines_dir: Path, extra: Sequence[str]) -> list[str]:  # fmt: skip
    """The app's command line of one search of the comparison."""
    return [
        sys.executable, "-m", "octosweep", "-m", f"+search={search}",
        f"name={search}_{tuner}_{repeat}", f"hydra.sweep.dir={sweep_dir}",
        f"hydra.sweeper.sampler.seed={repeat}", *TUNERS[tuner],
        f"hydra.sweeper.validation.test_seeds=[{','.join(map(str, test_seeds))}]",
        f"hydra.sweeper.validation.baselines_dir={baselines_dir}",
        "hydra.sweeper.validation.at_end=false", "progress_bar=false", *extra,
    ]  # fmt: skip


def run(command: list[str]) -> None:
    print("+ " + shlex.join(command), flush=True)
    code = subprocess.call(command)
    if code != 0:
        raise SystemExit(f"benchmarks.tuners: {shlex.join(command[:6])} ... exited with {code}")


def parse_seeds(text: str) -> list[int]:
    """``2000..2009`` or ``2000,2001``."""
    if ".." in text:
        low, high = text.split("..")
        return list(range(int(low), int(high) + 1))
    return [int(s) for s in text.split(",")]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m benchmarks.tuners",
        description="Compare tuners at one CPU budget: searches, their incumbents on test seeds, a page.",
    )
    parser.add_argument("--search", default="solve_cheap", help="the conf/search preset every tuner runs")
    parser.add_argument("--tuners", nargs="+", choices=sorted(TUNERS), help=f"default: {' '.join(DEFAULT_TUNERS)}")
    parser.add_argument("--repeats", type=int, default=3, help="searches per tuner, sampler seeds 0 ...")
    parser.add_argument("--test-seeds", type=parse_seeds, default=parse_seeds("2000..2009"),
                        help="seeds the incumbents and baselines are judged on (default 2000..2009)")  # fmt: skip
    parser.add_argument("--root", type=Path, default=Path("multirun/tuners"), help="where the searches live")
    parser.add_argument("--page", type=Path, default=Path("reports/tuners"), help="the results page's folder")
    parser.add_argument("--no-run", action="store_true", help="run nothing: write the page from what is there")
    parser.add_argument("--smoke", action="store_true", help="1 repeat, test seed 2000, runs of one tiny epoch, "
                        "2 trials a search (tuners random and tpe_hyperband unless --tuners): for CI")  # fmt: skip
    parser.add_argument(
        "overrides", nargs="*", help="extra app overrides of every search (e.g. hydra.sweeper.max_cpu_s=600)"
    )
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error("--repeats must be >= 1")
    if args.smoke:
        args.tuners, args.repeats, args.test_seeds = args.tuners or ["random", "tpe_hyperband"], 1, [2000]
        args.overrides = [*SMOKE, *args.overrides]
    args.tuners = args.tuners or list(DEFAULT_TUNERS)

    baselines_dir = args.root / "baselines"
    searches, commands = [], []
    for tuner in args.tuners:
        for repeat in range(args.repeats):
            sweep_dir = args.root / f"{tuner}_{repeat}"
            command = search_command(
                args.search, tuner, repeat, sweep_dir, args.test_seeds, baselines_dir, args.overrides
            )
            validate = [sys.executable, "-m", "octosweep.validate", str(sweep_dir)]
            if not args.no_run:
                run(command)
                run(validate)
            searches.append(Search(tuner, repeat, sweep_dir))
            commands += [shlex.join(["python", *command[1:]]), shlex.join(["python", *validate[1:]])]
    settings = [
        f"Command: `python -m benchmarks.tuners {shlex.join(argv if argv is not None else sys.argv[1:])}`",
        f"Search preset: `conf/search/{args.search}.yaml` (its budget, space, tasks and tuning seeds).",
        "Tuners: " + "; ".join(f"{t}: `{shlex.join(TUNERS[t])}`" for t in args.tuners) + ".",
        f"Repeats: {args.repeats} per tuner (`hydra.sweeper.sampler.seed` 0 ... {args.repeats - 1}).",
        f"Test seeds: {', '.join(map(str, args.test_seeds))}.",
    ]
    try:
        title = f"{args.search} searched by {', '.join(args.tuners)} at one budget"
        page = write_page(searches, args.page, title, commands, settings)
    except ValueError as error:
        print(f"benchmarks.tuners: error: {error}", file=sys.stderr)
        return 2
    print(page)
    return 0


if __name__ == "__main__":
    sys.exit(main())
