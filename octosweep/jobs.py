"""The job protocol between the training app and its Hydra plugins.

The MPI launcher starts each job as a child process of the app, ``octosweep.mpi_run``
starts a job's MPI ranks the same way, and the Optuna sweeper hands each job its trial.
What they must agree on lives here, once: the keys the plugins set on a job, how a child's
command line is built, how a job's ``JobReturn`` comes back from the child, and how the
pruner is rebuilt in the job from the spec the sweeper stores. The plugins import this
module, never the reverse; it stays torch-free because Hydra imports every plugin at start.
"""

from __future__ import annotations

import os
import pickle
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, Mapping, Sequence

from hydra.core.utils import JobReturn
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, ListConfig, OmegaConf

from octosweep.files import atomic_write

if TYPE_CHECKING:  # optuna is imported when a pruner is built: Hydra imports this at every start
    import optuna

# --- the keys the plugins set on a job --------------------------------------------------

# The launcher's ``ranks`` setting, passed to each job.
MPI_RANKS_KEY = "mpi.ranks"
# The sweeper tells each job its trial with these (``TrialConfig`` in octosweep.config).
TRIAL_STORAGE_KEY = "trial.storage"
TRIAL_STUDY_KEY = "trial.study_name"
TRIAL_NUMBER_KEY = "trial.number"
TRIAL_MEMBER_KEY = "trial.member"  # which of its trial's seeds x variants a job is
# None of them changes what a job trains, so none may be part of its run directory's name
# (conf/config.yaml's exclude_keys; a test checks): a resumed or re-queued job finds its dir.
PLUGIN_KEYS = (MPI_RANKS_KEY, TRIAL_STORAGE_KEY, TRIAL_STUDY_KEY, TRIAL_NUMBER_KEY, TRIAL_MEMBER_KEY)

# --- a job as a child process ------------------------------------------------------------

JOB_RETURN_CALLBACK = "octosweep_job_return"
# Hydra settings that belong to the process that starts the children, not to a child: a
# child is a plain single run in the directory it is given. The JobReturn callback too: the
# launcher gives it to the job it starts, and if that job passed it on to its MPI ranks, a
# failing rank's own JobReturn could overwrite the job's in the same file.
PARENT_ONLY_KEYS = (
    "hydra.mode",
    "hydra/launcher",
    "hydra.launcher",
    "hydra/sweeper",
    "hydra.sweeper",
    "hydra.run",
    "hydra.sweep",
    "hydra.output_subdir",
    "hydra.job.num",
    "hydra.job.id",
    f"hydra.callbacks.{JOB_RETURN_CALLBACK}",
)

RETURN_FILE = Path(".launcher") / "job_return.pkl"


def override_key(override: str) -> str:
    """``+a.b=1`` -> ``a.b``; ``~hydra/launcher`` -> ``hydra/launcher``."""
    return override.split("=", 1)[0].lstrip("+~")


def is_parent_only(override: str) -> bool:
    key = override_key(override)
    return any(key == k or key.startswith(k + ".") for k in PARENT_ONLY_KEYS)


def quoted(value: str) -> str:
    """``value`` as one Hydra override value (run dirs hold ``=`` and ``,``)."""
    if "'" in value:
        raise ValueError(f"cannot pass a path with a quote to Hydra: {value}")
    return f"'{value}'"


def _as_strings(overrides: Sequence[str] | ListConfig) -> list[str]:
    # Read unresolved: an override such as ``hydra.sweep.subdir=${hydra.job.num}`` is text.
    if isinstance(overrides, ListConfig):
        return [str(o) for o in OmegaConf.to_container(overrides, resolve=False)]  # type: ignore[union-attr]
    return list(overrides)


def child_overrides(
    task: Sequence[str] | ListConfig, hydra: Sequence[str] | ListConfig, run_dir: str | Path
) -> list[str]:
    """The command-line overrides that run the job ``task`` as a single run in ``run_dir``."""
    kept = [o for o in _as_strings(hydra) if not is_parent_only(o)]
    return [*_as_strings(task), *kept, f"hydra.run.dir={quoted(str(run_dir))}"]


def callback_override(name: str, target: type) -> str:
    """Adds the Hydra callback class ``target`` under ``hydra.callbacks.<name>``."""
    return f"++hydra.callbacks.{name}._target_={target.__module__}.{target.__qualname__}"


# How to start the app, for a process that is not the app's own: a SLURM job runs its task
# inside submitit's process (its launcher passes the app's command on in this variable), and a
# worker of a study (octosweep.worker) starts the app's jobs, not more workers.
APP_COMMAND_ENV = "OCTOSWEEP_APP_COMMAND"


def drive_app(command: Sequence[str]) -> None:
    """Declare that this process (and its children) start the app as ``python <command>``."""
    os.environ[APP_COMMAND_ENV] = shlex.join(command)


def app_command(app_module: str | None = None) -> list[str]:
    """How to start this app again: ``-m app_module``, else ``$OCTOSWEEP_APP_COMMAND``
    (:func:`drive_app`), else however this process was started."""
    if app_module:
        return ["-m", app_module]
    if os.environ.get(APP_COMMAND_ENV):
        return shlex.split(os.environ[APP_COMMAND_ENV])
    main_spec = getattr(sys.modules["__main__"], "__spec__", None)
    if main_spec is not None:  # started as ``python -m pkg``
        return ["-m", main_spec.name.removesuffix(".__main__")]
    return [str(Path(sys.argv[0]).resolve())]


def _portable(value: Any) -> Any:
    """``value`` if it survives pickling, else a RuntimeError that says what it was."""
    try:
        pickle.dumps(value)
        return value
    except Exception:
        if isinstance(value, BaseException):
            return RuntimeError(f"{type(value).__name__}: {value}")
        return RuntimeError(f"the job returned an unpicklable {type(value).__name__}")


def save_job_return(ret: JobReturn, path: Path) -> None:
    """Pickle ``ret`` to ``path`` atomically (a reader never sees half a file)."""
    ret.return_value = _portable(ret._return_value)
    # A plain config: a structured one pickles its dataclass, which the reader may not import.
    ret.cfg = OmegaConf.create(OmegaConf.to_container(ret.cfg, resolve=False))  # type: ignore[assignment]
    atomic_write(path, lambda f: pickle.dump(ret, f))


def load_job_return(path: Path) -> JobReturn | None:
    if not path.exists():
        return None
    with path.open("rb") as f:
        return pickle.load(f)


class SaveJobReturn(Callback):
    """Writes the finished job's JobReturn to ``<run dir>/.launcher/job_return.pkl``."""

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        save_job_return(job_return, Path(config.hydra.runtime.output_dir) / RETURN_FILE)


# --- the pruner, the same in the sweeper and in its jobs ----------------------------------

# Study user attribute that holds the pruner spec (a plain dict, see build_pruner).
PRUNER_ATTR = "octosweep.pruner"
# What a pruner step may be: an epoch or a unit of cost (octosweep.config.CostUnit's).
PRUNER_STEP_UNITS = ("epoch", "wall_s", "cpu_s", "updates", "env_steps")
# Study user attribute: {"members": [each trial member's overrides], "variants": [each member's
# variant, its overrides but the seed], "aggregate": "median" | ...}.
MEMBERS_ATTR = "octosweep.members"


MEMBER_ATTR_PREFIX = "octosweep.member_"


def member_attr(member: int) -> str:
    """Trial system attribute where member ``member``'s job publishes its per-step test
    success and its CPU seconds so far."""
    return f"{MEMBER_ATTR_PREFIX}{int(member)}"


def build_pruner(spec: Mapping[str, Any] | None) -> optuna.pruners.BasePruner:
    """Make the pruner a spec names: ``{"name": "none" | "median" | "hyperband", ...}``.

    median uses ``n_startup_trials``, ``n_warmup_steps``; hyperband uses ``min_resource``,
    ``max_resource`` (an int or "auto"), ``reduction_factor``; missing keys take Optuna's
    defaults. Steps are epochs, or ``step_size`` of the cost ``step_unit`` (octosweep.trial).
    With ``floor`` (and ``floor_step``), a trial none of whose members has shown more than
    ``floor`` by ``floor_step`` is cut as well, whatever the named pruner says; with
    ``variant_floor_step`` also one whose members of any one variant have all shown no more by then.
    """
    import optuna

    spec = dict(spec or {"name": "none"})
    name = spec.pop("name", "none")
    step_unit, step_size = spec.get("step_unit", "epoch"), spec.get("step_size", 1.0)
    if step_unit not in PRUNER_STEP_UNITS:
        raise ValueError(f"hydra.sweeper.pruner.step_unit must be one of {PRUNER_STEP_UNITS}, got {step_unit!r}")
    if not float(step_size) > 0:
        raise ValueError(f"hydra.sweeper.pruner.step_size must be > 0, got {step_size!r}")
    pruner: optuna.pruners.BasePruner
    if name == "none":
        pruner = optuna.pruners.NopPruner()
    elif name == "median":
        median_keys = ("n_startup_trials", "n_warmup_steps")
        pruner = optuna.pruners.MedianPruner(**{k: spec[k] for k in median_keys if spec.get(k) is not None})
    elif name == "hyperband":
        hyperband_keys = ("min_resource", "max_resource", "reduction_factor")
        pruner = optuna.pruners.HyperbandPruner(**{k: spec[k] for k in hyperband_keys if spec.get(k) is not None})
    else:
        raise ValueError(f"unknown pruner {name!r}: choose none, median or hyperband")
    variant_step = spec.get("variant_floor_step")
    if spec.get("floor") is None:
        if variant_step is not None:
            raise ValueError("hydra.sweeper.pruner.variant_floor_step needs a floor (hydra.sweeper.pruner.floor)")
        return pruner
    from octosweep.pruners import FloorPruner

    step = int(spec.get("floor_step") or 1)
    return FloorPruner(pruner, float(spec["floor"]), step, None if variant_step is None else int(variant_step))
