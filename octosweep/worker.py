"""``python -m octosweep.worker [overrides]``: one of many workers searching one Optuna study.

A worker is the Optuna sweeper (``hydra/sweeper=optuna``) taking one trial at a time: it
composes the same config as ``python -m octosweep -m`` with the same overrides (search
space, pruner, seeds_per_trial, variants, launcher, sweep dir), asks the study for the next
trial, runs the trial's members through the configured launcher, tells the result and asks
again, until the study holds ``n_trials`` counted trials. K workers started on one storage
(a SLURM array, or K processes on K machines) therefore search in parallel, each taking its
next trial as soon as its last one ends: no batch waits for the slowest trial of another.

Everything else is the sweeper's, shared, not repeated here (hydra_plugins/
octosweep_optuna_sweeper/_impl.py): the budget rule, heartbeats and the re-queueing of a
dead worker's trial, the failure limit, run directories and the sweep dir's outputs.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Callable, Sequence

import hydra
from omegaconf import DictConfig

from octosweep.jobs import drive_app

USAGE = """\
usage: python -m octosweep.worker [OVERRIDE ...]

Run trials of an Optuna study from its storage until the study has hydra.sweeper.n_trials
finished trials, one trial at a time (its seeds x variants as jobs of the configured
launcher). Start as many workers as trials should run at once, on one storage:

  python -m octosweep.worker +search=quick hydra.sweeper.storage=journal:/shared/tune.log

The overrides are those of the sweep it joins (python -m octosweep -m ...); the worker adds
hydra/sweeper=optuna and hydra.sweeper.n_jobs=1. Storage (hydra.sweeper.storage):
  journal:<path>                       a log file on a shared file system (NFS included)
  postgresql+psycopg2://user@host/db   a PostgreSQL server
  null                                 sqlite in the sweep dir: workers on one machine only
A trial whose worker dies is re-queued after hydra.sweeper.grace_period seconds without a
heartbeat. Failed trials count against n_trials; more than max_failure_rate * n_trials of
them stop every worker. Config help: python -m octosweep --help.
"""

# Appended to the user's overrides, so they win: a worker is the Optuna sweeper, one trial at a time.
WORKER_OVERRIDES = ("hydra.sweeper.n_jobs=1",)


def worker_argv(overrides: Sequence[str]) -> list[str]:
    """The Hydra command line (after the program name) of a worker given ``overrides``."""
    kept = [o for o in overrides if o not in ("-m", "--multirun")]
    return ["--multirun", "hydra/sweeper=optuna", *kept, *WORKER_OVERRIDES]


def run_worker(
    task_function: Callable[[DictConfig], Any],
    config_dir: Path,
    config_name: str,
    app: Sequence[str],
    overrides: Sequence[str],
) -> None:
    """Run ``task_function`` with the config ``config_name`` of ``config_dir`` as a worker;
    its jobs start as ``python <app>`` where the launcher starts processes."""
    if any(o in ("-h", "--help") for o in overrides):
        print(USAGE, end="")
        return
    drive_app(app)
    # hydra.main reads the command line from sys.argv. An absolute config dir: a relative
    # one would be taken relative to this module, not to the app's.
    sys.argv = [sys.argv[0], *worker_argv(overrides)]
    hydra.main(version_base="1.3", config_path=str(config_dir.resolve()), config_name=config_name)(task_function)()


def main() -> None:
    """``python -m octosweep.worker``: a worker of the training app (``python -m octosweep``)."""
    from octosweep.__main__ import main as app_main  # registers the config schema
    from octosweep.config import CONF_DIR

    run_worker(app_main.__wrapped__, CONF_DIR, "config", ["-m", "octosweep"], sys.argv[1:])


if __name__ == "__main__":
    main()
