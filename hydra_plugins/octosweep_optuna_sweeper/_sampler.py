"""Samplers of the Optuna sweeper."""

import zlib
from typing import Any

import numpy as np
import optuna
from optuna.distributions import BaseDistribution
from optuna.trial import FrozenTrial

from .config import SamplerConf


class TrialSeededRandomSampler(optuna.samplers.BaseSampler):
    """Random search whose draws depend only on (seed, trial number, parameter name).

    A RandomSampler seeded once per process would replay the first process's draws when a
    killed sweep is resumed or a second sweeper joins the study; seeding per trial gives
    trial n the same params whichever process runs it, and none repeats another's.
    """

    def __init__(self, seed: int) -> None:
        self._seed = seed

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial) -> dict[str, BaseDistribution]:
        return {}

    def sample_relative(
        self, study: optuna.Study, trial: FrozenTrial, search_space: dict[str, BaseDistribution]
    ) -> dict[str, Any]:
        return {}

    def sample_independent(
        self, study: optuna.Study, trial: FrozenTrial, param_name: str, param_distribution: BaseDistribution
    ) -> Any:
        entropy = [self._seed, trial.number, zlib.crc32(param_name.encode())]
        seed = int(np.random.SeedSequence(entropy).generate_state(1)[0])
        return optuna.samplers.RandomSampler(seed=seed).sample_independent(study, trial, param_name, param_distribution)


class TrialSeededTPESampler(optuna.samplers.TPESampler):
    """TPE whose random draws depend only on (seed, trial number, parameter name), as
    :class:`TrialSeededRandomSampler`'s do: a TPESampler seeded once per process starts its
    random start-up trials over in every process, so that a resumed study (or a second
    sweeper) asks again for params it has run, and finds their runs done."""

    def __init__(self, seed: int, **settings: Any) -> None:
        super().__init__(seed=seed, **settings)
        self._seed = seed
        self._random_sampler = TrialSeededRandomSampler(seed)  # type: ignore[assignment]

    def before_trial(self, study: optuna.Study, trial: FrozenTrial) -> None:
        # The model's own draws (candidates from the Parzen estimators) too.
        self._rng.rng.seed(int(np.random.SeedSequence([self._seed, trial.number]).generate_state(1)[0]))
        super().before_trial(study, trial)


def build_sampler(conf: SamplerConf) -> optuna.samplers.BaseSampler:
    """The sampler ``hydra.sweeper.sampler`` names."""
    if conf.name == "random":
        return optuna.samplers.RandomSampler() if conf.seed is None else TrialSeededRandomSampler(conf.seed)
    if conf.name == "tpe":
        # constant_liar keeps parallel trials of a batch (or of other sweepers) apart.
        settings = {"n_startup_trials": conf.n_startup_trials, "constant_liar": True}
        if conf.seed is None:
            return optuna.samplers.TPESampler(**settings)
        return TrialSeededTPESampler(conf.seed, **settings)
    raise ValueError(f"unknown sampler {conf.name!r}: choose random or tpe")
