"""Structured config of the Optuna sweeper, registered as ``hydra/sweeper=optuna``."""
# No "from __future__ import annotations" in this package: Hydra scans its modules without
# registering them in sys.modules, where dataclasses look string annotations up.

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore


@dataclass
class SamplerConf:
    """``random`` (the default) or ``tpe``, seeded."""

    name: str = "random"
    seed: Optional[int] = 0
    # TPE only: random trials before the model takes over.
    n_startup_trials: int = 10
    # Random draws (random search's, TPE's start-up trials) around what is known: each searched
    # key's value in the composed config is its centre. A number: a normal of sd prior_width
    # times its range (on its log scale where tagged log), truncated to it; a choice: its
    # centre with chance prior_choice. null: uniform (_sampler.TrialSeededPriorSampler).
    prior_width: Optional[float] = None
    prior_choice: Optional[float] = None

    @property
    def has_prior(self) -> bool:
        """Whether the random draws lie around a centre (prior_width or prior_choice set)."""
        return self.prior_width is not None or self.prior_choice is not None


@dataclass
class PrunerConf:
    """``none``, ``median`` or ``hyperband``, on steps of ``step_unit`` (see octosweep.jobs.build_pruner)."""

    name: str = "median"
    n_startup_trials: int = 5
    n_warmup_steps: int = 0
    min_resource: int = 1
    max_resource: Any = "auto"
    reduction_factor: int = 3
    # What a pruner step is: an epoch, or step_size of a cost (cpu_s, updates, env_steps,
    # wall_s), so that steps, warm-up and Hyperband's resources count cost, whatever an
    # epoch of a trial's config costs. At step k a run counts with the test success of its
    # last epoch that ended within k x step_size (0 before its first).
    step_unit: str = "epoch"
    step_size: float = 1.0
    # Also cut a trial none of whose members has shown more than floor by floor_step (null:
    # no floor): success is sparse, every early value is 0, and the pruners above promote ties.
    floor: Optional[float] = None
    floor_step: int = 1
    # And, from variant_floor_step on (null: never), cut it once the members of any one variant
    # (a task) have all shown at most floor at every step so far: an easy task solved lifts the
    # aggregate while the hard one goes nowhere.
    variant_floor_step: Optional[int] = None


@dataclass
class ValidationConf:
    """The held-out half of the protocol (``python -m octosweep.validate SWEEP_DIR``): the
    study's best trial (the incumbent) run again on ``test_seeds`` (disjoint from the tuning
    seeds seed_base ... seed_base + seeds_per_trial - 1), on every variant, beside each
    baseline, then a results page (SWEEP_DIR/validation/README.md)."""

    # Seeds results are reported on; never the tuning seeds. A claim wants 10 or more.
    test_seeds: List[int] = field(default_factory=list)
    # Name -> overrides, each run with the search's fixed overrides, e.g. {"her_ddpg": ["agent=her_ddpg"]}.
    baselines: Dict[str, List[str]] = field(default_factory=dict)
    # Extra overrides of every validation run (incumbent and baselines), e.g. a larger stop.max_cost.
    overrides: List[str] = field(default_factory=list)
    # Validate once the study has ended (every sweeper process that ends does; with several
    # workers, run the command once they all have).
    at_end: bool = False
    # Where the baselines' runs live, so that repeats of a search share them; null: the sweep
    # dir's sibling <study_name>_baselines. The incumbent's go to the sweep dir's sibling <sweep>_incumbent.
    baselines_dir: Optional[str] = None
    # The validation runs' launcher (hydra/launcher=...) and its jobs at once (null: its default).
    launcher: str = "local"
    max_parallel: Optional[int] = None


@dataclass
class OptunaSweeperConf:
    _target_: str = "hydra_plugins.octosweep_optuna_sweeper.optuna_sweeper.OptunaSweeper"
    study_name: str = "octosweep"
    # Any SQLAlchemy URL (postgresql+psycopg2://user@host/db for a server), or journal:<path>
    # for Optuna's JournalStorage on a shared file system (octosweep/storage.py);
    # null = sqlite:///<absolute sweep dir>/optuna.db.
    storage: Optional[str] = None
    direction: str = "maximize"
    # Trials of the whole study (all sweeper processes together, resumed runs included).
    n_trials: int = 20
    # The study's budget in CPU seconds of its runs (what their members have published, all
    # sweepers together): no trial starts once it is spent, so that searches compare at one
    # cost, however many trials each affords (n_trials still bounds the count). null: none.
    max_cpu_s: Optional[float] = None
    # Trials launched together in one batch through the configured launcher (a worker,
    # python -m octosweep.worker, takes 1: several workers run trials without batches).
    n_jobs: int = 1
    # Each trial's params run as members, one job each: this many seeds (seed_base,
    # seed_base + 1, ...: apart from the seeds results are reported on) on each of the
    # `variants` (strings of overrides, e.g. ["task=wall_far", "task=office"]; none: the
    # job as it is). Its value is the members' `aggregate` (median, mean, min or iqm), and
    # the pruner judges that aggregate step by step.
    seeds_per_trial: int = 1
    seed_base: int = 1000
    variants: List[str] = field(default_factory=list)
    aggregate: str = "median"
    # How the variants combine (null: `aggregate` over all members at once): `aggregate` over
    # each variant's members, then this over the variants; min makes a trial as good as its
    # worst variant, for the objective and for the pruner alike.
    variant_aggregate: Optional[str] = None
    # The sweep stops once more than this fraction of n_trials has failed.
    max_failure_rate: float = 0.5
    # A trial whose sweeper has not beaten its heart for grace_period seconds is taken as
    # left behind by a killed sweeper: it is failed and re-queued with the same params. A
    # sweeper whose remaining budget is held by other processes polls every heartbeat_interval.
    heartbeat_interval: int = 10
    grace_period: int = 60
    sampler: SamplerConf = field(default_factory=SamplerConf)
    pruner: PrunerConf = field(default_factory=PrunerConf)
    # Search space in Hydra's override grammar, e.g. {"agent.actor_lr": "tag(log, interval(1e-4, 1e-2))"}.
    params: Dict[str, Any] = field(default_factory=dict)
    # Trials to run before sampling any: each a mapping of some of `params` to values (the
    # sampler draws the others), e.g. the defaults, so that the search starts from what is
    # known. Queued once per study (a resumed sweep does not queue them again).
    enqueue: List[Dict[str, Any]] = field(default_factory=list)
    validation: ValidationConf = field(default_factory=ValidationConf)


@dataclass
class GridSweeperConf(OptunaSweeperConf):
    """``hydra/sweeper=grid``: Hydra's basic sweeper (the grid of the command line's
    ``key=a,b`` sweeps, nothing sampled), which also takes and ignores the Optuna sweeper's
    settings, so that a search preset's runs can be run again on a grid:
    ``python -m octosweep -m +search=quick agent.actor_lr=0.001 seed=0,1 hydra/sweeper=grid``
    (what python -m octosweep.validate starts)."""

    _target_: str = "hydra_plugins.octosweep_optuna_sweeper.optuna_sweeper.GridSweeper"
    # Jobs per launch (null: all at once), as Hydra's basic sweeper.
    max_batch_size: Optional[int] = None


ConfigStore.instance().store(group="hydra/sweeper", name="optuna", node=OptunaSweeperConf, provider="octosweep")
ConfigStore.instance().store(group="hydra/sweeper", name="grid", node=GridSweeperConf, provider="octosweep")
