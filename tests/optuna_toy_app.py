"""A tiny Hydra app for the Optuna sweeper tests.

Its objective is a cheap deterministic function of its params, reported per "epoch" to the
trial through octosweep.trial the way the training app does it (save the epoch, then let
optuna.TrialPruned propagate); each epoch "costs" ``epoch_cpu_s`` CPU seconds.
``record_dir`` gets one empty file per run,
``<trial number>-<pid>``, so that tests can see which process ran which trial and when a
trial has started. ``optuna_toy_app.py --worker [overrides]`` runs it as a worker of a
study (octosweep.worker), as ``python -m octosweep.worker`` runs the training app.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from octosweep.run_files import EpochRecord
from octosweep.trial import open_trial

ROOT = Path(__file__).resolve().parents[1]


def sweep_command(sweep_dir: Path, *overrides: str) -> list[str]:
    """The command line of an Optuna sweep of this app into ``sweep_dir``."""
    return [sys.executable, __file__, "-m", "hydra/sweeper=optuna", f"hydra.sweep.dir={sweep_dir}", *overrides]


def worker_command(sweep_dir: Path, *overrides: str) -> list[str]:
    """The command line of a worker (octosweep.worker) of this app's study in ``sweep_dir``."""
    return [sys.executable, __file__, "--worker", f"hydra.sweep.dir={sweep_dir}", *overrides]


def sweep_env() -> dict[str, str]:
    """Environment in which Hydra finds hydra_plugins/ and octosweep in the source tree."""
    return {**os.environ, "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "0"}


def objective(cfg: DictConfig) -> float:
    """Highest at x = 1, y = 0.3, from 0.1 per layer; seed s adds s / 1000."""
    return float(cfg.x - (cfg.y - 0.3) ** 2 + 0.1 * cfg.layers + cfg.seed / 1000)


@hydra.main(version_base=None, config_path="optuna_toy_conf", config_name="config")
def main(cfg: DictConfig) -> float | None:
    reporter = open_trial(cfg.trial, HydraConfig.get().runtime.output_dir)
    if cfg.record_dir is not None:
        Path(cfg.record_dir).mkdir(parents=True, exist_ok=True)
        (Path(cfg.record_dir) / f"{cfg.trial.number}-{os.getpid()}").touch()
    if cfg.fail_above is not None and cfg.x > cfg.fail_above:
        raise RuntimeError(f"x = {cfg.x} > fail_above = {cfg.fail_above}")
    out = Path(HydraConfig.get().runtime.output_dir)
    value, records = float("nan"), []
    for epoch in range(cfg.epochs):
        time.sleep(cfg.epoch_s)
        # A learning curve that rises to the objective: the ranking of trials is the same
        # at every epoch, which is what a median pruner compares.
        value = objective(cfg) * (epoch + 1) / cfg.epochs
        (out / "epoch.txt").write_text(f"{epoch}\n")
        records.append(EpochRecord(epoch + 1, 0, 0, 0.0, value, 0.0, 0.0, 0.0, 0.0, 0.0, (epoch + 1) * cfg.epoch_cpu_s))
        if reporter is not None:
            reporter.report_records(records)
    if reporter is not None:
        reporter.finish(records)
    return None if cfg.return_none else value


if __name__ == "__main__":
    if sys.argv[1:2] == ["--worker"]:
        from octosweep.worker import run_worker

        run_worker(main.__wrapped__, Path(__file__).parent / "optuna_toy_conf", "config", [__file__], sys.argv[2:])
    else:
        main()
