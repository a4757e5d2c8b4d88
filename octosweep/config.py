"""The schema of a run's configuration, and the checks Hydra's types cannot express.

The dataclasses are registered with Hydra's ConfigStore as ``schema`` and named first in
``conf/config.yaml``'s defaults, so every composed config is type checked (enums reject
unknown reward/observation types and goal frames, naming the key). :func:`validate` adds the
range checks and raises a one-line ``ValueError`` naming the offending key.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any, List, Mapping, Optional, cast

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from envs.options import BackendName, CollisionMode, GoalFrame, ObservationType, RewardType


def plain(option: Any) -> Any:
    """A config value as plain data: an enum member becomes its string (what the envs and
    file formats take); anything else is returned as it is."""
    return option.value if isinstance(option, Enum) else option


class Algo(str, Enum):
    ddpg = "ddpg"
    td3 = "td3"
    sac = "sac"
    tqc = "tqc"  # sb3-contrib's
    crossq = "crossq"  # sb3-contrib's


class Activation(str, Enum):
    """The hidden layers' activation function of actor and critic."""

    relu = "relu"
    tanh = "tanh"
    elu = "elu"
    leaky_relu = "leaky_relu"


class TargetUpdate(str, Enum):
    """When target networks move towards the trained ones: once per cycle (the thesis's
    agent, OpenAI baselines) or after every gradient step (SB3's TD3/SAC), by 1 - polyak."""

    cycle = "cycle"
    step = "step"


class GoalSelection(str, Enum):
    """Which later goals HER relabels a transition with (SB3's ``GoalSelectionStrategy``):
    one achieved later in its episode (the thesis's), the episode's last, or any of it."""

    future = "future"
    final = "final"
    episode = "episode"


class ObjectiveName(str, Enum):
    last5_mean = "last5_mean"
    auc = "auc"
    time_to_solve = "time_to_solve"
    # time_to_solve, where an unsolved run scores the cost its test-success curve points to.
    projected_time_to_solve = "projected_time_to_solve"


class CostUnit(str, Enum):
    """What time to solve is counted in."""

    wall_s = "wall_s"
    cpu_s = "cpu_s"  # summed over ranks; unlike wall seconds, not inflated by a busy machine
    updates = "updates"
    env_steps = "env_steps"


class LoggerName(str, Enum):
    """Live progress besides progress.csv: none, or TensorBoard event files (rank 0, <run dir>/tensorboard/)."""

    none = "none"
    tensorboard = "tensorboard"  # needs the [tensorboard] extra


class GradReduce(str, Enum):
    """How the ranks combine their gradients (octosweep.distributed)."""

    mean = "mean"
    sum = "sum"


@dataclass
class TaskConfig:
    """Which registered environment, and what to pass it beyond the top-level types."""

    name: str = MISSING
    id: str = MISSING
    max_episode_steps: int = MISSING
    # 100 on tasks with random start or goal, 1 on fixed ones (docs/environments.md, Tasks).
    eval_episodes: int = 100
    kwargs: dict[str, Any] = field(default_factory=dict)


@dataclass
class AgentConfig:
    """An off-policy HER agent; the defaults are the thesis's (docs/environments.md, Agent and training protocol)."""

    name: str = MISSING
    algo: Algo = MISSING
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    buffer_size: int = 1_000_000
    polyak: float = 0.95
    action_l2: float = 1.0
    random_eps: float = 0.3
    noise_eps: float = 0.2
    replay_k: int = 4
    goal_selection: GoalSelection = GoalSelection.future
    # Critic targets over this many steps of an episode (n-step returns, rewards relabelled
    # with the HER goal at every step); 1: the thesis's one-step target.
    n_step: int = 1
    hidden_size: int = 256
    n_hidden: int = 3
    activation: Activation = Activation.relu
    target_update: TargetUpdate = TargetUpdate.cycle
    # Normalise observations and goals by running mean and std (baselines); off: raw values.
    normalize_obs: bool = True
    # None: 1 - 1/T with T the task's max_episode_steps.
    gamma: Optional[float] = None
    clip_target: bool = True
    obs_clip: float = 200.0
    norm_eps: float = 0.01
    norm_clip: float = 5.0
    # TD3 and CrossQ: the actor steps every this many updates (CrossQ's own 3 is
    # conf/agent/her_crossq.yaml's).
    policy_delay: int = 2
    # TD3 only.
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    # TQC only: quantiles per critic, and how many of each critic's top quantiles the target
    # leaves out (sb3-contrib's defaults, the TQC paper's).
    n_quantiles: int = 25
    top_quantiles_to_drop_per_net: int = 2
    # TQC and CrossQ: how many critics (sb3-contrib's default; TD3 and SAC keep SB3's 2).
    n_critics: int = 2
    # CrossQ only: the batch renormalisation layers' running-statistics rate, and the
    # training steps they normalise by batch statistics alone before the running ones
    # take part (sb3-contrib's defaults).
    batch_norm_momentum: float = 0.01
    renorm_warmup_steps: int = 100_000


class EpisodeEnd(str, Enum):
    """What ends an episode, in training, test and evaluation rollouts alike
    (docs/environments.md, Success and episode end)."""

    # Success (or a collision, with end_on_collision) ends it; its success is read there.
    terminate = "terminate"
    # OpenAI baselines' HER, which the thesis ran: every episode runs T steps whatever the env
    # says, and its success is is_success at the last step.
    fixed_horizon = "fixed_horizon"


@dataclass
class ProtocolConfig:
    """The thesis's epoch / cycle / batch protocol, per worker."""

    n_cycles: int = 50
    rollouts_per_cycle: int = 2
    # A cycle's training rollouts last this share of T (the task's max_episode_steps, rounded,
    # at least 2 steps or T); 1: T, the thesis's. Less: the episodes still open then are cut there
    # (time-limit ends, so HER relabels within what was played) and the next cycle starts
    # from a reset. Test rollouts always have the whole T.
    rollout_share: float = 1.0
    n_batches: int = 40
    # An epoch of at least this many gradient steps instead of n_cycles cycles: the fewest
    # whole cycles of n_batches that reach it. A search that varies n_batches sets it, so that
    # every trial is tested (and seen by the pruner) after the same updates, not after 10
    # cycles of whatever size it drew. null: n_cycles.
    epoch_updates: Optional[int] = None
    batch_size: int = 256
    n_test_rollouts: int = 10
    episode_end: EpisodeEnd = EpisodeEnd.terminate


@dataclass
class ObjectiveConfig:
    """What a run returns to a sweeper (octosweep.objective)."""

    name: ObjectiveName = ObjectiveName.last5_mean
    # The test success that counts as solved (time_to_solve, and result.json's `solved`);
    # stop.threshold replaces it when set.
    threshold: float = 0.9
    # time_to_solve: counted in wall seconds, CPU seconds, updates or env steps.
    unit: CostUnit = CostUnit.wall_s
    # time_to_solve of a run never solved: minus its budget x (penalty - final test success).
    unsolved_penalty: float = 2.0


@dataclass
class CurriculumConfig:
    """A goal curriculum (docs/environments.md, Goal curriculum): training episodes' goals
    pulled toward their start (the env's ``goal_scale``), pushed out as the agent reaches
    them. Test episodes keep the task's goals, so test success, time to solve and the stop
    rule measure the task itself."""

    # The first epoch's goal_scale, in (0, 1]; null: no curriculum (every goal the task's).
    goal_scale: Optional[float] = None
    # After each epoch trained below 1, n_test_rollouts more deterministic episodes at its
    # goal_scale (the curriculum test); where their success reaches `success`, the next
    # epoch's goal_scale is `step` higher (at most 1).
    step: float = 0.25
    success: float = 0.8


@dataclass
class StopConfig:
    """Stop a run once solved: test success >= threshold for patience epochs in a row."""

    threshold: Optional[float] = None  # null: run every epoch
    patience: int = 1
    # Also end the run once it has cost this much, counted in objective.unit (checked after
    # each epoch), whatever `epochs` says; null: epochs alone bound it. time_to_solve scores
    # a run that ends unsolved as one that spent this whole budget, so that a cheap run that
    # learnt nothing does not rank above a costly one that came close.
    max_cost: Optional[float] = None
    # In a sweep on time_to_solve: end a run still unsolved once it has cost this many times
    # the best trial's time to solve so far: past that it can no longer help its trial beat
    # the best one. null: off.
    beat_best: Optional[float] = None


@dataclass
class MPIConfig:
    ranks: int = 1
    grad_reduce: GradReduce = GradReduce.mean
    # Every this many updates, ranks verify their parameters are identical.
    check_every: int = 1000


class BadCheckpoint(str, Enum):
    """What a resume does when a checkpoint file is unusable (truncated, corrupted, tampered)."""

    fail = "fail"  # a one-line error naming the file
    previous = "previous"  # go back to the set before it (one epoch or a few cycles earlier)


class ConfigChange(str, Enum):
    """What a run directory holding a run of another config does (octosweep.identity)."""

    error = "error"  # stop with one line naming every key that differs
    restart = "restart"  # move the old run aside and train afresh
    keep = "keep"  # go on with the run as it is (skip it, or resume it), noting the change


@dataclass
class ResumeConfig:
    """How a killed or preempted run continues from its checkpoints (octosweep.rundir), and
    what a run directory whose run had another config does (octosweep.identity)."""

    on_bad_checkpoint: BadCheckpoint = BadCheckpoint.fail
    on_config_change: ConfigChange = ConfigChange.error


@dataclass
class TrialConfig:
    """Set by the Optuna sweeper for each job; null in plain runs."""

    storage: Optional[str] = None
    study_name: Optional[str] = None
    number: Optional[int] = None
    # Which of the trial's members (seeds x variants) this job is; null: the only one.
    member: Optional[int] = None


@dataclass
class Config:
    task: TaskConfig = MISSING
    agent: AgentConfig = MISSING
    name: str = "default"
    seed: int = 0
    epochs: int = 10
    reward_type: RewardType = RewardType.sparse
    observation_type: ObservationType = ObservationType.continuous
    # observation_type=raycast: how far the rays reach, in steps (docs/environments.md, Raycast).
    ray_range: float = 4.0
    # Memory: the observation is the last frame_stack frames, oldest first (docs/environments.md).
    frame_stack: int = 1
    goal_frame: GoalFrame = GoalFrame.absolute
    # What a blocked move does (docs/environments.md, Collisions); stay is the thesis's.
    collision: CollisionMode = CollisionMode.stay
    # Scale-invariant stepping (thesis 5.4.2): where the tree is free up to this many depths
    # coarser, the step and the observation grow 2x a depth (docs/environments.md); 0: off.
    step_levels: int = 0
    backend: BackendName = BackendName.compiled
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    stop: StopConfig = field(default_factory=StopConfig)
    mpi: MPIConfig = field(default_factory=MPIConfig)
    trial: TrialConfig = field(default_factory=TrialConfig)
    resume: ResumeConfig = field(default_factory=ResumeConfig)
    # Intra-op threads per process; 1 lets parallel jobs or ranks share the cores.
    torch_threads: int = 1
    # Evaluate the final policy and write episodes.parquet.
    evaluate: bool = True
    # Zero-shot evaluations of the final policy once the run ends, each into
    # <run dir>/transfer/<target>/ as `python -m octosweep.evaluate ... task=...` writes them:
    # a target is "task=NAME [task.KEY=VALUE ...]". They change nothing the run trains, and a
    # finished run given a new one evaluates it without training again.
    transfer: List[str] = field(default_factory=list)
    # Episodes per target; null: each target task's eval_episodes.
    transfer_episodes: Optional[int] = None
    # None: a bar in single runs, none in multiruns.
    progress_bar: Optional[bool] = None
    # Each epoch's progress row also as TensorBoard scalars (step = env_steps): logger=tensorboard.
    logger: LoggerName = LoggerName.none
    # The conf/tuned/ file that applied to this agent and task (each sets its own name), or null.
    tuned: Optional[str] = None
    # A finished run directory whose final policy and normaliser this run starts from
    # (fine-tuning, octosweep/fine_tune.py); null: fresh networks.
    init_from: Optional[str] = None


CONF_DIR = Path(__file__).resolve().parents[1] / "conf"


def flatten(tree: Mapping[str, Any], prefix: str = "", hashable: bool = False) -> dict[str, Any]:
    """A nested mapping as ``{"a.b.c": value}``; ``hashable`` turns lists into tuples."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}.", hashable))
        elif hashable and isinstance(value, list):
            flat[name] = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        else:
            flat[name] = value
    return flat


@functools.cache
def schema_defaults(hashable: bool = False) -> dict[str, Any]:
    """The schema's keys with a default, flattened (``hashable``: as :func:`flatten`'s). What
    a run recorded before a key existed ran with: a key is added with the default that keeps
    what came before (protocol.rollout_share=1, agent.n_step=1, agent.n_quantiles for the
    agents that have no quantiles). Cached: read it, never change it."""
    defaults: dict[str, Any] = {}
    # Config's agent and task are MISSING (a config group picks them): their schemas apart.
    for prefix, schema in (("", Config), ("agent.", AgentConfig), ("task.", TaskConfig)):
        tree = OmegaConf.to_container(OmegaConf.structured(schema), throw_on_missing=False, enum_to_str=True)
        defaults.update(flatten(cast(dict, tree), prefix, hashable))
    return {key: value for key, value in defaults.items() if value != "???"}


def run_dir_name(override_dirname: str) -> str:
    """A run directory's name from its overrides: readable while short, and hashed past 100
    characters (file names stop at 255 bytes); the same overrides always give the same name,
    which is what lets the same command find, skip or resume its runs."""
    if not override_dirname:
        return "defaults"
    # A path among the overrides (task.kwargs.map=/data/scan.ply) must not nest directories.
    override_dirname = override_dirname.replace("/", "%2F")
    if len(override_dirname) <= 100:
        return override_dirname
    digest = hashlib.sha1(override_dirname.encode()).hexdigest()[:12]
    return f"{override_dirname[:80]}...{digest}"


def register_schema() -> None:
    """Register the schema (ConfigStore ``schema``) and the ``run_dir_name`` resolver."""
    ConfigStore.instance().store(name="schema", node=Config)
    OmegaConf.register_new_resolver("run_dir_name", run_dir_name, replace=True)


def compose(*overrides: str) -> DictConfig:
    """The config ``python -m octosweep OVERRIDES`` would run, without running it (for tests,
    benchmarks, notebooks and the app's transfer targets). Interpolations of ``hydra.*`` keys
    are not available."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    register_schema()
    if GlobalHydra.instance().is_initialized():  # inside the app (its transfer targets): its own Hydra
        return hydra_compose(config_name="config", overrides=list(overrides))
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=list(overrides))


# key -> (predicate, what it must be)
_RANGES: dict[str, tuple[Any, str]] = {
    "epochs": (lambda v: v >= 1, ">= 1"),
    "seed": (lambda v: v >= 0, ">= 0"),
    "torch_threads": (lambda v: v >= 1, ">= 1"),
    "task.max_episode_steps": (lambda v: v >= 1, ">= 1"),
    "task.eval_episodes": (lambda v: v >= 0, ">= 0"),
    "transfer_episodes": (lambda v: v is None or v >= 1, ">= 1 or null"),
    "agent.actor_lr": (lambda v: v > 0, "> 0"),
    "agent.critic_lr": (lambda v: v > 0, "> 0"),
    "agent.buffer_size": (lambda v: v >= 1, ">= 1"),
    "agent.polyak": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "agent.action_l2": (lambda v: v >= 0, ">= 0"),
    "agent.random_eps": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "agent.noise_eps": (lambda v: v >= 0, ">= 0"),
    "agent.replay_k": (lambda v: v >= 0, ">= 0"),
    "agent.n_step": (lambda v: v >= 1, ">= 1"),
    "agent.hidden_size": (lambda v: v >= 1, ">= 1"),
    "agent.n_hidden": (lambda v: v >= 1, ">= 1"),
    "agent.gamma": (lambda v: v is None or 0 < v < 1, "in (0, 1) or null"),
    "agent.obs_clip": (lambda v: v > 0, "> 0"),
    "agent.norm_eps": (lambda v: v > 0, "> 0"),
    "agent.norm_clip": (lambda v: v > 0, "> 0"),
    "agent.policy_delay": (lambda v: v >= 1, ">= 1"),
    "agent.n_quantiles": (lambda v: v >= 1, ">= 1"),
    "agent.top_quantiles_to_drop_per_net": (lambda v: v >= 0, ">= 0"),
    "agent.n_critics": (lambda v: v >= 1, ">= 1"),
    "agent.batch_norm_momentum": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "agent.renorm_warmup_steps": (lambda v: v >= 0, ">= 0"),
    "protocol.n_cycles": (lambda v: v >= 1, ">= 1"),
    "protocol.rollouts_per_cycle": (lambda v: v >= 1, ">= 1"),
    "protocol.rollout_share": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "protocol.n_batches": (lambda v: v >= 0, ">= 0"),
    "protocol.epoch_updates": (lambda v: v is None or v >= 1, ">= 1 or null"),
    "protocol.batch_size": (lambda v: v >= 1, ">= 1"),
    "protocol.n_test_rollouts": (lambda v: v >= 1, ">= 1"),
    "objective.threshold": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "objective.unsolved_penalty": (lambda v: v >= 1, ">= 1"),
    "curriculum.goal_scale": (lambda v: v is None or 0 < v <= 1, "in (0, 1] or null"),
    "curriculum.step": (lambda v: v > 0, "> 0"),
    "curriculum.success": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "stop.threshold": (lambda v: v is None or 0 <= v <= 1, "in [0, 1] or null"),
    "stop.patience": (lambda v: v >= 1, ">= 1"),
    "stop.max_cost": (lambda v: v is None or v > 0, "> 0 or null"),
    "stop.beat_best": (lambda v: v is None or v >= 1, ">= 1 or null"),
    "mpi.ranks": (lambda v: v >= 1, ">= 1"),
    "mpi.check_every": (lambda v: v >= 1, ">= 1"),
}


def validate(cfg: DictConfig) -> None:
    """Raise ``ValueError("<key> must be ..., got ...")`` for the first out-of-range value."""
    for key, (ok, what) in _RANGES.items():
        node, _, leaf = key.rpartition(".")
        value = (cfg[node] if node else cfg)[leaf]
        if not ok(value):
            raise ValueError(f"{key} must be {what}, got {value!r}")
    _validate_episode_end(cfg)
    if "goal_scale" in cfg.task.kwargs and cfg.curriculum.goal_scale is not None:  # the curriculum sets it
        raise ValueError(
            f"task.kwargs.goal_scale must not be set with curriculum.goal_scale, got {cfg.task.kwargs.goal_scale!r}"
        )
    agent = cfg.agent
    # TQC's target keeps n_quantiles - top_quantiles_to_drop_per_net of each critic's quantiles.
    if plain(agent.algo) == Algo.tqc.value and agent.top_quantiles_to_drop_per_net >= agent.n_quantiles:
        raise ValueError(
            f"agent.top_quantiles_to_drop_per_net must be < agent.n_quantiles ({agent.n_quantiles}), "
            f"got {agent.top_quantiles_to_drop_per_net!r}"
        )
    if cfg.stop.beat_best is not None and not plain(cfg.objective.name).endswith("time_to_solve"):
        raise ValueError(
            "stop.beat_best needs objective.name=time_to_solve (it compares times to solve), "
            f"got {plain(cfg.objective.name)!r}"
        )


def _validate_episode_end(cfg: DictConfig) -> None:
    """protocol.episode_end alone says what ends an episode: the env kwargs that would say
    otherwise are refused rather than left to contradict it."""
    kwargs = cfg.task.kwargs
    if "terminate_on_success" in kwargs:  # the trainer sets it from protocol.episode_end
        raise ValueError(
            f"task.kwargs.terminate_on_success must not be set (set protocol.episode_end), "
            f"got {kwargs.terminate_on_success!r}"
        )
    if plain(cfg.protocol.episode_end) == EpisodeEnd.fixed_horizon.value and kwargs.get("end_on_collision", False):
        raise ValueError(
            f"task.kwargs.end_on_collision must be false with protocol.episode_end=fixed_horizon, "
            f"got {kwargs.end_on_collision!r}"
        )


def solve_threshold(cfg: DictConfig) -> float:
    """The test success at which a run counts as solved: ``stop.threshold`` when the run
    stops on it, else ``objective.threshold``."""
    return float(cfg.objective.threshold if cfg.stop.threshold is None else cfg.stop.threshold)


def cycles_per_epoch(protocol: Mapping[str, Any]) -> int:
    """The cycles an epoch runs: ``n_cycles``, or with ``epoch_updates`` set the fewest whole
    cycles of ``n_batches`` gradient steps that reach it (``n_cycles`` where a cycle has none)."""
    epoch_updates, n_batches = protocol.get("epoch_updates"), int(protocol["n_batches"])
    if epoch_updates is None or n_batches == 0:
        return int(protocol["n_cycles"])
    return -(-int(epoch_updates) // n_batches)
