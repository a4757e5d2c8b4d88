"""The job side of an Optuna sweep: report each epoch to the trial the sweeper created.

The Optuna sweeper (``hydra/sweeper=optuna``) gives every job its trial's identity as the
overrides ``trial.storage``, ``trial.study_name`` and ``trial.number``. The pruner must be
the same in the job as in the sweeper, so the sweeper stores its spec in the study's user
attributes and :func:`open_trial` rebuilds it from there.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import optuna

# Study user attribute that holds the pruner spec (a plain dict, see build_pruner).
PRUNER_ATTR = "octosweep.pruner"


def build_pruner(spec: Mapping[str, Any] | None) -> optuna.pruners.BasePruner:
    """Make the pruner a spec names: ``{"name": "none" | "median" | "hyperband", ...}``.

    median uses ``n_startup_trials``, ``n_warmup_steps``; hyperband uses ``min_resource``,
    ``max_resource`` (an int or "auto"), ``reduction_factor``; missing keys take Optuna's
    defaults. Steps are epochs.
    """
    spec = dict(spec or {"name": "none"})
    name = spec.pop("name", "none")
    if name == "none":
        return optuna.pruners.NopPruner()
    if name == "median":
        keys = ("n_startup_trials", "n_warmup_steps")
        return optuna.pruners.MedianPruner(**{k: spec[k] for k in keys if spec.get(k) is not None})
    if name == "hyperband":
        keys = ("min_resource", "max_resource", "reduction_factor")
        return optuna.pruners.HyperbandPruner(**{k: spec[k] for k in keys if spec.get(k) is not None})
    raise ValueError(f"unknown pruner {name!r}: choose none, median or hyperband")


class TrialReporter:
    """Reports one job's per-epoch objective to its Optuna trial and asks the pruner."""

    def __init__(self, trial: optuna.Trial) -> None:
        self.trial = trial

    @property
    def number(self) -> int:
        return self.trial.number

    def report(self, epoch: int, value: float) -> None:
        """Record ``value`` at step ``epoch``; raise ``optuna.TrialPruned`` if the pruner says stop.

        A NaN is recorded as such (the pruner treats it as the worst value) rather than
        dropped, so that a diverging run is pruned instead of looking unobserved.
        """
        value = float(value)
        self.trial.report(value, step=int(epoch))
        if self.trial.should_prune():
            shown = "nan" if math.isnan(value) else f"{value:.4g}"
            raise optuna.TrialPruned(f"trial {self.number} pruned at epoch {epoch} (value {shown})")


def open_trial(trial_cfg: Mapping[str, Any] | None) -> TrialReporter | None:
    """Attach to the sweeper's trial named by ``trial_cfg``; None outside an Optuna sweep."""
    if trial_cfg is None or trial_cfg.get("storage") is None:
        return None
    if trial_cfg.get("study_name") is None or trial_cfg.get("number") is None:
        raise ValueError("trial.storage is set but trial.study_name or trial.number is null")
    storage = optuna.storages.RDBStorage(str(trial_cfg["storage"]))
    name, number = str(trial_cfg["study_name"]), int(trial_cfg["number"])
    trial_id = storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(name), number)
    study = optuna.load_study(study_name=name, storage=storage)
    study.pruner = build_pruner(study.user_attrs.get(PRUNER_ATTR))
    return TrialReporter(optuna.trial.Trial(study, trial_id))
