"""Samplers of the Optuna sweeper."""

import math
import zlib
from typing import Any, Dict, Optional

import numpy as np
import optuna
from optuna.distributions import BaseDistribution, CategoricalDistribution, FloatDistribution, IntDistribution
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
        seed = self._draw_seed(trial, param_name)
        return optuna.samplers.RandomSampler(seed=seed).sample_independent(study, trial, param_name, param_distribution)

    def _draw_seed(self, trial: FrozenTrial, param_name: str) -> int:
        entropy = [self._seed, trial.number, zlib.crc32(param_name.encode())]
        return int(np.random.SeedSequence(entropy).generate_state(1)[0])


class TrialSeededPriorSampler(TrialSeededRandomSampler):
    """Random draws around a centre (what is known: each searched key's value in the composed
    config), seeded per trial as :class:`TrialSeededRandomSampler`'s are.

    A number is a normal around its centre, of sd ``width`` times its range on its own scale
    (its log where the space tags it log), truncated to the range; a choice is its centre with
    chance ``choice``, else one of the others. ``width`` or ``choice`` None, a key without a
    centre, or a centre outside its range or choices: uniform, as random search. Many knobs
    drawn uniformly at once put nearly every draw far from a config that works on every task;
    this keeps the start-up draws near one, while the range still lets the model go anywhere.
    """

    def __init__(self, seed: int, centre: Dict[str, Any], width: Optional[float], choice: Optional[float]) -> None:
        super().__init__(seed)
        self._centre, self._width, self._choice = dict(centre), width, choice

    def sample_independent(
        self, study: optuna.Study, trial: FrozenTrial, param_name: str, param_distribution: BaseDistribution
    ) -> Any:
        centre, rng = self._centre.get(param_name), np.random.default_rng(self._draw_seed(trial, param_name))
        if isinstance(param_distribution, CategoricalDistribution):
            choices = list(param_distribution.choices)
            if self._choice is not None and centre in choices and len(choices) > 1:
                others = [c for c in choices if c != centre]
                return centre if rng.random() < self._choice else others[int(rng.integers(len(others)))]
        elif isinstance(param_distribution, (FloatDistribution, IntDistribution)):
            if self._width is not None and isinstance(centre, (int, float)) and not isinstance(centre, bool):
                if param_distribution.low <= centre <= param_distribution.high:
                    return _around(param_distribution, float(centre), self._width, rng)
        return super().sample_independent(study, trial, param_name, param_distribution)


def _around(dist: FloatDistribution | IntDistribution, centre: float, width: float, rng: np.random.Generator) -> Any:
    """A draw of ``dist`` from a normal around ``centre`` (sd ``width`` of the range on the
    distribution's scale) truncated to its range, on its step grid."""
    scale = (math.log, math.exp) if dist.log else (float, float)
    low, high = scale[0](dist.low), scale[0](dist.high)
    mid = scale[0](centre)
    for _ in range(1000):  # rejection: the truncated normal, exactly
        u = rng.normal(mid, width * (high - low))
        if low <= u <= high:
            break
    else:
        u = min(max(u, low), high)
    value = scale[1](u)
    if dist.step is not None:  # an int's grid, or a stepped float's
        value = dist.low + dist.step * round((value - dist.low) / dist.step)
    value = min(max(value, dist.low), dist.high)
    return int(round(value)) if isinstance(dist, IntDistribution) else float(value)


class TrialSeededTPESampler(optuna.samplers.TPESampler):
    """TPE whose random draws depend only on (seed, trial number, parameter name), as
    :class:`TrialSeededRandomSampler`'s do: a TPESampler seeded once per process starts its
    random start-up trials over in every process, so that a resumed study (or a second
    sweeper) asks again for params it has run, and finds their runs done."""

    def __init__(self, seed: int, start_up: Optional[TrialSeededRandomSampler] = None, **settings: Any) -> None:
        super().__init__(seed=seed, **settings)
        self._seed = seed
        self._random_sampler = start_up or TrialSeededRandomSampler(seed)  # type: ignore[assignment]

    def before_trial(self, study: optuna.Study, trial: FrozenTrial) -> None:
        # The model's own draws (candidates from the Parzen estimators) too.
        self._rng.rng.seed(int(np.random.SeedSequence([self._seed, trial.number]).generate_state(1)[0]))
        super().before_trial(study, trial)


def check_sampler(conf: SamplerConf) -> None:
    """A ValueError for a prior setting out of its range."""
    if conf.prior_width is not None and not conf.prior_width > 0:
        raise ValueError(f"hydra.sweeper.sampler.prior_width must be > 0 or null, got {conf.prior_width}")
    if conf.prior_choice is not None and not 0 <= conf.prior_choice <= 1:
        raise ValueError(f"hydra.sweeper.sampler.prior_choice must be in [0, 1] or null, got {conf.prior_choice}")


def build_sampler(conf: SamplerConf, centre: Optional[Dict[str, Any]] = None) -> optuna.samplers.BaseSampler:
    """The sampler ``hydra.sweeper.sampler`` names; with ``conf.prior_width`` or
    ``conf.prior_choice``, its random draws (all of random search's, TPE's start-up trials)
    around ``centre`` (:class:`TrialSeededPriorSampler`)."""
    check_sampler(conf)
    # A prior needs per-trial draws; unseeded, it draws its seed once.
    seed = conf.seed
    if seed is None and conf.has_prior:
        seed = int(np.random.SeedSequence().generate_state(1)[0])
    random = None
    if conf.has_prior:
        random = TrialSeededPriorSampler(seed, centre or {}, conf.prior_width, conf.prior_choice)
    if conf.name == "random":
        if random is not None:
            return random
        return optuna.samplers.RandomSampler() if seed is None else TrialSeededRandomSampler(seed)
    if conf.name == "tpe":
        # constant_liar keeps parallel trials of a batch (or of other sweepers) apart.
        settings = {"n_startup_trials": conf.n_startup_trials, "constant_liar": True}
        if seed is None:
            return optuna.samplers.TPESampler(**settings)
        return TrialSeededTPESampler(seed, start_up=random, **settings)
    raise ValueError(f"unknown sampler {conf.name!r}: choose random or tpe")
