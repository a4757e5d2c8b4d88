"""Running one Hydra job of this app in a child process, and getting its JobReturn back.

Shared by the launcher (one child per job) and ``octosweep.mpi_run`` (one child per MPI rank).
It stays light (no torch) because Hydra imports every plugin module at start-up.
"""

from __future__ import annotations

import os
import pickle
import sys
import tempfile
from pathlib import Path
from typing import Any, Sequence

from hydra.core.utils import JobReturn
from hydra.experimental.callback import Callback
from omegaconf import DictConfig, ListConfig, OmegaConf

JOB_RETURN_CALLBACK = "octosweep_job_return"

# Hydra settings that belong to the process that starts the children, not to a child: a
# child is a plain single run in the directory it is given. The JobReturn callback too: the
# launcher gives it to the job it starts, and if that job passed it on to its MPI ranks, a
# failing rank's own JobReturn could overwrite the job's in the same file.
PARENT_ONLY_KEYS = ("hydra.mode", "hydra/launcher", "hydra.launcher", "hydra/sweeper", "hydra.sweeper",
                    "hydra.run", "hydra.sweep", "hydra.output_subdir", "hydra.job.num", "hydra.job.id",
                    f"hydra.callbacks.{JOB_RETURN_CALLBACK}")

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
        return list(OmegaConf.to_container(overrides, resolve=False))
    return list(overrides)


def child_overrides(task: Sequence[str] | ListConfig, hydra: Sequence[str] | ListConfig,
                    run_dir: str | os.PathLike) -> list[str]:
    """The command-line overrides that run the job ``task`` as a single run in ``run_dir``."""
    kept = [o for o in _as_strings(hydra) if not is_parent_only(o)]
    return [*_as_strings(task), *kept, f"hydra.run.dir={quoted(str(run_dir))}"]


def callback_override(name: str, target: type) -> str:
    """Adds the Hydra callback class ``target`` under ``hydra.callbacks.<name>``."""
    return f"++hydra.callbacks.{name}._target_={target.__module__}.{target.__qualname__}"


def app_command(app_module: str | None = None) -> list[str]:
    """How to start this app again: ``-m app_module``, else however this process was started."""
    if app_module:
        return ["-m", app_module]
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
    ret.cfg = OmegaConf.create(OmegaConf.to_container(ret.cfg, resolve=False))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    with os.fdopen(fd, "wb") as f:
        pickle.dump(ret, f)
    os.replace(tmp, path)


def load_job_return(path: Path) -> JobReturn | None:
    if not path.exists():
        return None
    with path.open("rb") as f:
        return pickle.load(f)


class SaveJobReturn(Callback):
    """Writes the finished job's JobReturn to ``<run dir>/.launcher/job_return.pkl``."""

    def on_job_end(self, config: DictConfig, job_return: JobReturn, **kwargs: Any) -> None:
        save_job_return(job_return, Path(config.hydra.runtime.output_dir) / RETURN_FILE)
