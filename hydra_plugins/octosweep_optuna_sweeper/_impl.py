"""The Optuna sweeper: ask trials, launch them in batches through Hydra's launcher, tell results.

The study lives in storage (SQLite in the sweep dir by default, a database server, or a
journal file on a shared file system: octosweep.storage), so the same command run again
resumes it and several sweeper processes can share it: ``python -m octosweep.worker`` is such
a process, one trial at a time (octosweep/worker.py). Budget
rule: a trial runs only if fewer than ``n_trials`` counted trials have a lower number and,
with ``max_cpu_s``, while the counted trials' runs have spent less CPU than that.
Trial numbers are dense and unique per study (Optuna locks the study row to assign them),
so processes racing for the last slot cannot overshoot. Not counted: trials failed for a
lost heartbeat that were re-queued (their retry counts instead) and trials skipped as
over budget.
"""

import fcntl
import logging
import math
import threading
import time
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Sequence

import optuna
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.plugins import Plugins
from hydra.core.utils import JobReturn, JobStatus
from hydra.errors import CompactHydraException
from hydra.plugins.launcher import Launcher
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig, OmegaConf
from optuna.storages import RetryHeartbeatStaleTrialCallback, fail_stale_trials
from optuna.storages._heartbeat import BaseHeartbeat  # Optuna exports no public path to it
from optuna.trial import FrozenTrial, TrialState

from octosweep.files import write_text
from octosweep.jobs import (
    MEMBERS_ATTR,
    PRUNER_ATTR,
    TRIAL_MEMBER_KEY,
    TRIAL_NUMBER_KEY,
    TRIAL_STORAGE_KEY,
    TRIAL_STUDY_KEY,
    build_pruner,
)
from octosweep.member_aggregate import TrialAggregate
from octosweep.storage import describe, normalized, open_storage
from octosweep.trial import member_costs, trial_cpu_s

from ._outputs import write_outputs
from ._sampler import build_sampler, check_sampler
from ._search_space import SearchSpace, format_value, parse_search_space
from .config import PrunerConf, SamplerConf, ValidationConf

log = logging.getLogger(__name__)

# User attribute of a trial that was asked but not run because the budget was spent.
SKIPPED_ATTR = "octosweep.skipped"
# User attribute of a finished trial: the CPU seconds its members' runs spent.
CPU_ATTR = "cpu_s"


@contextmanager
def _heartbeat_warnings_off() -> Iterator[None]:
    """Silence Optuna's notes that heartbeats are experimental and meant for Study.optimize:
    this sweeper uses them on purpose with ask-and-tell, beating from its own thread."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used")
        yield


class SweeperSettingError(CompactHydraException, ValueError):
    """A bad ``hydra.sweeper`` setting: Hydra prints it as its one-line message."""


class SweepFailedError(CompactHydraException):
    """Too many trials failed (Hydra prints a compact exception as its message alone)."""


class ValidationFailedError(CompactHydraException):
    """The validation at the study's end (hydra.sweeper.validation.at_end) could not run or
    left runs without a result: one line."""


def check_test_seeds(test_seeds: Sequence[int], tuning_seeds: Sequence[int]) -> None:
    """The test seeds must be disjoint from the tuning seeds (SweeperSettingError, one line)."""
    shared = sorted(set(test_seeds) & set(tuning_seeds))
    if shared:
        raise SweeperSettingError(
            f"hydra.sweeper.validation.test_seeds share {', '.join(map(str, shared))} with the tuning seeds "
            f"{tuning_seeds[0]}..{tuning_seeds[-1]} (hydra.sweeper.seed_base, seeds_per_trial): "
            "results must come from seeds the search never saw"
        )


@dataclass
class TrialCounts:
    """Counted trials of a study by state (see the module docstring for what counts)."""

    finished: int = 0
    failed: int = 0
    running: int = 0


def counted(trials: Sequence[FrozenTrial]) -> List[FrozenTrial]:
    """The trials that use up the n_trials budget."""
    retried = {t.system_attrs["failed_trial"] for t in trials if "failed_trial" in t.system_attrs}
    return [t for t in trials if t.number not in retried and SKIPPED_ATTR not in t.user_attrs]


def spent_cpu_s(trials: Iterable[FrozenTrial]) -> float:
    """CPU seconds the study's runs have spent so far: each run once, at the most any trial
    published for it (a re-queued trial resumes its failed one's runs, and params asked twice
    find their runs done)."""
    spent: dict[str, float] = {}
    for trial in trials:
        for run, cpu_s in member_costs(trial.system_attrs, trial.number).items():
            spent[run] = max(cpu_s, spent.get(run, 0.0))
    return sum(spent.values())


def count_trials(trials: Iterable[FrozenTrial]) -> TrialCounts:
    counts = TrialCounts()
    for trial in trials:
        counts.finished += trial.state.is_finished()
        counts.failed += trial.state == TrialState.FAIL
        counts.running += trial.state == TrialState.RUNNING
    return counts


def trial_outcome(job: JobReturn) -> tuple[TrialState, Optional[float], str]:
    """The state and value a job's return gives its trial, and why for the log.

    The job's return value is the objective; a job that raised optuna.TrialPruned (Hydra
    records it as FAILED with the exception as its return value) was pruned; anything else,
    a None or a NaN included, is a failure.
    """
    result = job._return_value
    if job.status == JobStatus.COMPLETED:
        try:
            value = float(result)
        except (TypeError, ValueError):
            return TrialState.FAIL, None, f"the job returned {result!r}, not a number"
        if not math.isfinite(value):
            return TrialState.FAIL, None, f"the job returned {value}"
        return TrialState.COMPLETE, value, f"value {value:.6g}"
    if isinstance(result, optuna.TrialPruned):
        return TrialState.PRUNED, None, str(result)
    return TrialState.FAIL, None, f"{type(result).__name__}: {result}"


def members_outcome(
    outcomes: Sequence[tuple[TrialState, Optional[float], str]], labels: Sequence[str], how: TrialAggregate
) -> tuple[TrialState, Optional[float], str]:
    """A trial's state and value from its members' (state, value, reason): failed if any
    member failed, pruned if any was pruned (the pruner cut the members as a group), else
    complete with ``how`` their values combine."""
    for wanted in (TrialState.FAIL, TrialState.PRUNED):
        hit = [
            f"{label}: {reason}" for label, (state, _, reason) in zip(labels, outcomes, strict=True) if state == wanted
        ]
        if hit:
            return wanted, None, "; ".join(hit)
    values = [float(value) for _, value, _ in outcomes]
    value = how(values)
    if len(values) == 1:
        return TrialState.COMPLETE, value, f"value {value:.6g}"
    return TrialState.COMPLETE, value, f"{how} {value:.6g} of {', '.join(f'{v:.6g}' for v in values)}"


def trial_members(variants: Sequence[str], seeds: Sequence[int]) -> list[list[str]]:
    """The overrides of each member of a trial: every variant on every seed."""
    return [[*variant.split(), f"seed={seed}"] for variant in (variants or [""]) for seed in seeds]


def requeue(study: optuna.Study, trial: FrozenTrial) -> None:
    """Queue a failed trial's params again as a new trial, however often they were retried:
    its jobs find the runs of the failed one and resume them from their checkpoints."""
    with _heartbeat_warnings_off():
        RetryHeartbeatStaleTrialCallback(max_retry=None)(study, trial)


class Heartbeat:
    """Records a heartbeat for the given trials every ``interval`` seconds, in a thread.

    A trial whose heartbeat is older than the storage's grace period is taken as orphaned
    by a killed sweeper: fail_stale_trials fails it and :func:`requeue` queues it again.
    """

    def __init__(self, storage: BaseHeartbeat, trial_ids: Sequence[int], interval: float) -> None:
        self._storage, self._trial_ids, self._interval = storage, list(trial_ids), interval
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="optuna-heartbeat", daemon=True)

    def _beat(self) -> None:
        while not self._stop.wait(self._interval):
            for trial_id in self._trial_ids:
                self._storage.record_heartbeat(trial_id)

    def __enter__(self) -> "Heartbeat":
        self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        self._thread.join()


def _plain(node: Any) -> dict:
    """A config node (DictConfig, dataclass or dict) as a plain dict."""
    return OmegaConf.to_container(OmegaConf.create(node), resolve=True)


def search_centre(config: DictConfig, space: SearchSpace) -> Dict[str, Any]:
    """Each searched key's value in the composed config (the preset's, with the command line's
    fixed overrides), where it is a plain value: the centre of a prior's draws."""
    centre = {}
    for name in space.distributions:
        value = OmegaConf.select(config, name, default=None)
        if isinstance(value, Enum):  # a structured config's enum field, as an override names it
            value = value.name
        if isinstance(value, (bool, int, float, str)):
            centre[name] = value
    return centre


class OptunaSweeperImpl(Sweeper):
    """Hydra sweeper that samples ``params`` with Optuna, ``n_jobs`` trials per launch."""

    def __init__(
        self,
        study_name: str,
        storage: Optional[str],
        direction: str,
        n_trials: int,
        max_cpu_s: Optional[float],
        n_jobs: int,
        seeds_per_trial: int,
        seed_base: int,
        variants: Optional[Sequence[str]],
        aggregate: str,
        variant_aggregate: Optional[str],
        max_failure_rate: float,
        heartbeat_interval: int,
        grace_period: int,
        sampler: SamplerConf,
        pruner: PrunerConf,
        params: Optional[DictConfig],
        enqueue: Optional[Sequence[Any]] = None,
        validation: Optional[ValidationConf] = None,
    ) -> None:
        if n_trials < 1 or n_jobs < 1:
            raise ValueError(f"hydra.sweeper: n_trials ({n_trials}) and n_jobs ({n_jobs}) must be >= 1")
        if heartbeat_interval < 1 or grace_period <= heartbeat_interval:
            raise ValueError("hydra.sweeper: need heartbeat_interval >= 1 and grace_period > heartbeat_interval")
        self.study_name, self.storage_url, self.direction = study_name, storage, direction
        if seeds_per_trial < 1:
            raise ValueError(f"hydra.sweeper.seeds_per_trial must be >= 1, got {seeds_per_trial}")
        if max_cpu_s is not None and not max_cpu_s > 0:
            raise ValueError(f"hydra.sweeper.max_cpu_s must be > 0 or null, got {max_cpu_s}")
        self.n_trials, self.n_jobs, self.max_failure_rate = n_trials, n_jobs, max_failure_rate
        self.max_cpu_s = max_cpu_s
        self.seeds = [seed_base + k for k in range(seeds_per_trial)]
        self.members = trial_members(list(variants or []), self.seeds)
        # trial_members puts the seed last: the rest is the member's variant.
        variant_of = tuple(" ".join(member[:-1]) for member in self.members)
        self.aggregate = TrialAggregate(aggregate, variant_aggregate, variant_of)
        self.heartbeat_interval, self.grace_period = heartbeat_interval, grace_period
        self.sampler_conf = SamplerConf(**_plain(sampler))
        check_sampler(self.sampler_conf)  # its mistakes, before anything runs
        self.pruner_spec = _plain(pruner)
        self.pruner = build_pruner(self.pruner_spec)
        self.params = _plain(params or {})
        self.enqueue = [_plain(entry) for entry in enqueue or []]
        self.validation = ValidationConf(**_plain(validation or ValidationConf()))
        self.hydra_context: Optional[HydraContext] = None
        self.config: Optional[DictConfig] = None
        self.launcher: Optional[Launcher] = None

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.hydra_context, self.config = hydra_context, config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def sweep(self, arguments: List[str]) -> List[Sequence[JobReturn]]:
        assert self.config is not None and self.launcher is not None and self.hydra_context is not None
        self._check_validation()
        parser = OverridesParser.create(config_loader=self.hydra_context.config_loader)
        space = parse_search_space(parser, self.params, arguments)
        centre = search_centre(self.config, space)
        sampler = build_sampler(self.sampler_conf, centre)
        if self.sampler_conf.has_prior:
            drawn = ", ".join(f"{k}={format_value(v)}" for k, v in centre.items()) or "(no key has one)"
            log.info(f"Optuna sweeper: random draws around the config's values: {drawn}")
        sweep_dir = Path(self.config.hydra.sweep.dir).absolute()
        sweep_dir.mkdir(parents=True, exist_ok=True)

        # A relative path would resolve against each job's working directory.
        url = normalized(self.storage_url) if self.storage_url else f"sqlite:///{sweep_dir / 'optuna.db'}"
        with _heartbeat_warnings_off():
            storage = open_storage(
                url,
                "hydra.sweeper.storage",
                heartbeat_interval=self.heartbeat_interval,
                grace_period=self.grace_period,
                stale_trial_callback=requeue,
            )
        assert isinstance(storage, BaseHeartbeat)  # both kinds of storage keep heartbeats
        # Atomically: the workers of a study write it at once.
        write_text(sweep_dir / "multirun.yaml", OmegaConf.to_yaml(self.config))
        study = optuna.create_study(
            storage=storage,
            study_name=self.study_name,
            sampler=sampler,
            pruner=self.pruner,
            direction=self.direction,
            load_if_exists=True,
        )
        self._enqueue(study, space)
        study.set_user_attr(PRUNER_ATTR, self.pruner_spec)
        members = {
            "members": [" ".join(m) for m in self.members],
            "variants": list(self.aggregate.variants),
            "aggregate": self.aggregate.how,
            "variant_aggregate": self.aggregate.across,
        }
        study.set_user_attr(MEMBERS_ATTR, members)
        log.info(
            f"Optuna sweeper: study {self.study_name!r} in {describe(url)}, {self.n_trials} trials"
            + (f" or {self.max_cpu_s:g} CPU s" if self.max_cpu_s else "")
            + " of "
            f"{len(self.members)} member(s) ({self.aggregate} of {', '.join(map(' '.join, self.members))}), "
            f"{len(space.distributions)} params: {', '.join(space.distributions) or '(none)'}"
        )

        returns: List[Sequence[JobReturn]] = []
        try:
            while trials := self._ask_batch(study, space, storage):
                returns.append(self._run_batch(study, space, storage, trials, url))
        finally:
            # Also after too many failures: the table and plots show what went wrong.
            self._report(study, sweep_dir)
        if self.validation.at_end:
            self._validate_once(study, sweep_dir)
        return returns

    def _check_validation(self) -> None:
        """hydra.sweeper.validation's mistakes, before any trial runs: one line each."""
        from octosweep.validate import ValidationError, merged

        check_test_seeds(self.validation.test_seeds, self.seeds)
        if self.validation.at_end and not self.validation.test_seeds:
            raise SweeperSettingError("hydra.sweeper.validation.at_end needs hydra.sweeper.validation.test_seeds")
        named = {"overrides": self.validation.overrides}
        named.update({f"baselines.{name}": list(o) for name, o in self.validation.baselines.items()})
        for name, overrides in named.items():
            try:
                merged(overrides)
            except ValidationError as error:
                raise SweeperSettingError(f"hydra.sweeper.validation.{name}: {error}") from None

    def _validate_once(self, study: optuna.Study, sweep_dir: Path) -> None:
        """Validate once the study has all its trials, in one of the study's sweepers: with
        several workers, the last to end does it (a lock keeps two that end together apart)."""
        finished = sum(t.state.is_finished() for t in study.get_trials(deepcopy=False))
        if finished < self.n_trials:
            log.info(f"Optuna sweeper: {finished} of {self.n_trials} trials done; the last sweeper to end validates")
            return
        sweep_dir.mkdir(parents=True, exist_ok=True)
        with open(sweep_dir / ".validation.lock", "a") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                log.info("Optuna sweeper: another sweeper of this study validates it")
                return
            self._validate(sweep_dir)

    @staticmethod
    def _validate(sweep_dir: Path) -> None:
        """The incumbent on the test seeds beside the baselines, and the results page."""
        from octosweep.validate import validate_sweep

        log.info(f"Optuna sweeper: validating the best trial (hydra.sweeper.validation.at_end) in {sweep_dir}")
        try:
            page = validate_sweep(sweep_dir, echo=log.info)
        except ValueError as error:  # octosweep.validate's, the analysis's, the storage's: one line each
            raise ValidationFailedError(f"Optuna sweeper: validation: {error}") from error
        log.info(f"Optuna sweeper: validation page {page}")

    def _enqueue(self, study: optuna.Study, space: SearchSpace) -> None:
        """Queue the ``enqueue`` trials that the study does not hold yet (in any state)."""
        for i, params in enumerate(self.enqueue):
            unknown = sorted(set(params) - set(space.distributions))
            if unknown:
                raise SweeperSettingError(
                    f"hydra.sweeper.enqueue[{i}]: {', '.join(unknown)} not in the search space "
                    f"(hydra.sweeper.params: {', '.join(space.distributions) or 'none'})"
                )
            study.enqueue_trial(params, skip_if_exists=True)

    @staticmethod
    def _report(study: optuna.Study, sweep_dir: Path) -> None:
        result = write_outputs(study, sweep_dir)
        best = result["best"]
        log.info(f"Optuna sweeper: trials {result['trials']}; results in {sweep_dir}")
        if best is None:
            log.info("Optuna sweeper: no trial completed")
        else:
            log.info(f"Optuna sweeper: best trial {best['number']}: value {best['value']:.6g}, params {best['params']}")

    def _ask_batch(self, study: optuna.Study, space: SearchSpace, storage: BaseHeartbeat) -> List[optuna.Trial]:
        """Up to n_jobs new trials within budget; waits while other processes hold the rest."""
        while True:
            with _heartbeat_warnings_off():
                fail_stale_trials(study)
            every = study.get_trials(deepcopy=False)
            counts = count_trials(counted(every))
            if counts.failed > self.max_failure_rate * self.n_trials:
                raise SweepFailedError(
                    f"Optuna sweeper: {counts.failed} trials failed, more than max_failure_rate "
                    f"{self.max_failure_rate} of n_trials {self.n_trials}; "
                    f"see the job logs under {self.config.hydra.sweep.dir}"
                )
            slots = min(self.n_jobs, self.n_trials - counts.finished - counts.running)
            if self.max_cpu_s is not None and spent_cpu_s(every) >= self.max_cpu_s:
                slots = 0
                if counts.running == 0:
                    log.info(
                        f"Optuna sweeper: the study's {self.max_cpu_s:g} CPU s (hydra.sweeper.max_cpu_s) are spent"
                    )
            if slots > 0:
                break
            if counts.running == 0:
                return []
            # The budget is held by trials of other sweepers: they finish, or their heartbeat
            # stops and the trial comes back re-queued for us to run.
            time.sleep(self.heartbeat_interval)
        trials = []
        for _ in range(slots):
            with _heartbeat_warnings_off():
                trial = study.ask(space.distributions)
            storage.record_heartbeat(trial._trial_id)
            below = [t for t in counted(study.get_trials(deepcopy=False)) if t.number < trial.number]
            if len(below) >= self.n_trials:
                # Another process took the last slot between our count and this ask.
                trial.set_user_attr(SKIPPED_ATTR, "over n_trials")
                study.tell(trial, state=TrialState.FAIL)
                break
            trials.append(trial)
        return trials

    def _run_batch(
        self, study: optuna.Study, space: SearchSpace, storage: BaseHeartbeat, trials: List[optuna.Trial], url: str
    ) -> Sequence[JobReturn]:
        """Launch one job per trial and member, all at once, and tell Optuna how each trial ended."""
        assert self.launcher is not None
        k = len(self.members)
        # The member's overrides go last: they win over the same keys among the fixed ones.
        batch = [
            space.job_overrides(t.params) + self._identity(t, url) + [f"{TRIAL_MEMBER_KEY}={m}", *member]
            for t in trials
            for m, member in enumerate(self.members)
        ]
        try:
            self.validate_batch_is_legal(batch)
            with Heartbeat(storage, [t._trial_id for t in trials], self.heartbeat_interval):
                # Job numbers follow trial numbers (exactly so unless another sweeper interleaves).
                results = self.launcher.launch(batch, initial_job_idx=trials[0].number * k)
        except BaseException as stop:
            for trial in trials:
                study.tell(trial, state=TrialState.FAIL, skip_if_finished=True)
            if isinstance(stop, (SystemExit, KeyboardInterrupt)):
                # Stopped by a signal, the runs checkpointed: re-queued now, as a resume would
                # re-queue the stale trials, so that each trial ends when it stopped and not
                # when the study resumes (a search's wall time leaves the pause out).
                for trial in trials:
                    requeue(study, study._storage.get_trial(trial._trial_id))
                log.warning(f"Optuna sweeper: trial(s) {', '.join(str(t.number) for t in trials)} re-queued")
            raise
        labels = [",".join(member) for member in self.members]  # "task=office,seed=1000"
        for i, trial in enumerate(trials):
            outcomes = [trial_outcome(job) for job in results[i * k : (i + 1) * k]]
            state, value, reason = members_outcome(outcomes, labels, self.aggregate)
            try:
                for label, (_, member_value, _) in zip(labels, outcomes, strict=True):
                    if member_value is not None:
                        trial.set_user_attr(label, member_value)
                spent = trial_cpu_s(study._storage.get_trial_system_attrs(trial._trial_id))
                trial.set_user_attr(CPU_ATTR, round(spent, 3))
                study.tell(trial, value, state=state)
            except (optuna.exceptions.UpdateFinishedTrialError, ValueError):
                if not study._storage.get_trial(trial._trial_id).state.is_finished():
                    raise
                # Its heartbeat stalled for grace_period (a paused process, an overloaded
                # machine or file system): another process failed it and re-queued its params.
                log.warning(
                    f"Optuna sweeper: trial {trial.number} was taken as stale by another process "
                    f"(no heartbeat for {self.grace_period} s) and re-queued; its retry counts, "
                    f"not this result ({reason})"
                )
                continue
            log.info(f"Optuna sweeper: trial {trial.number} {state.name}: {reason}; params {trial.params}")
        return results

    def _identity(self, trial: optuna.Trial, url: str) -> List[str]:
        """Overrides that tell the job its trial.

        The training app keeps these keys out of its run dir's name, so a re-queued trial
        (same params) finds the dir of the killed one and resumes from its checkpoint.
        """
        return [
            f"{TRIAL_STORAGE_KEY}={format_value(url)}",
            f"{TRIAL_STUDY_KEY}={format_value(self.study_name)}",
            f"{TRIAL_NUMBER_KEY}={trial.number}",
        ]
