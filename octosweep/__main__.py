"""``python -m octosweep [overrides]``: train one run; ``-m`` for a multirun (Hydra)."""

from __future__ import annotations

import sys

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import CompactHydraException
from hydra.types import RunMode
from omegaconf import DictConfig

from octosweep.config import CONF_DIR, register_schema

register_schema()


class JobError(CompactHydraException, ValueError):
    """A user's mistake in one job of a multirun: Hydra prints it as its one line, where it
    would print a traceback for any other error."""


# An absolute path: Hydra resolves a relative one against the calling module, which differs
# between `python -m octosweep` (the file) and an import of this module (its package).
@hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")
def main(cfg: DictConfig) -> float | None:
    from octosweep.app import train_app

    try:
        return train_app(cfg)
    except ValueError as error:
        # A user's mistake: one line, not a traceback. In a multirun the job fails on its
        # own (its launcher says what the sweep does next).
        if HydraConfig.get().mode == RunMode.MULTIRUN:
            raise JobError(f"octosweep: error: {error}") from error
        print(f"octosweep: error: {error}", file=sys.stderr)
        sys.exit(2)


def cli() -> None:
    """The ``octosweep`` command: :func:`main`, with Hydra's own check of its mode flags
    (one of ``--run``, ``-m``, ``--cfg``, ``--info``), which fails before any config is
    composed, as one line too."""
    try:
        main()
    except ValueError as error:
        if not str(error).startswith("Only one of --run"):
            raise
        hint = "for one job's config: drop -m and give each swept key one value"
        print(f"octosweep: error: {error} ({hint})", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    cli()
