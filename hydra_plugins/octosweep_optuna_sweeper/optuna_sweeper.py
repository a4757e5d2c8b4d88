"""``hydra/sweeper=optuna``: the Sweeper class Hydra instantiates.

Hydra imports every public module of ``hydra_plugins`` at each start of the app (and of each
job and rank), so this one stays thin: the sweeper itself, with Optuna and SQLAlchemy, is
imported from ``_impl`` only when a sweep is actually configured to use it.
"""

from typing import Any, List, Optional, Sequence

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.utils import JobReturn
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig


class OptunaSweeper(Sweeper):
    """Delegates to :class:`~hydra_plugins.octosweep_optuna_sweeper._impl.OptunaSweeperImpl`;
    takes the fields of ``OptunaSweeperConf`` (config.py)."""

    def __init__(self, **settings: Any) -> None:
        from ._impl import OptunaSweeperImpl

        self.sweeper = OptunaSweeperImpl(**settings)

    def setup(self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig) -> None:
        self.sweeper.setup(hydra_context=hydra_context, task_function=task_function, config=config)

    def sweep(self, arguments: List[str]) -> List[Sequence[JobReturn]]:
        return self.sweeper.sweep(arguments)


class GridSweeper(BasicSweeper):
    """``hydra/sweeper=grid`` (config.py, ``GridSweeperConf``): Hydra's basic sweeper over the
    command line's sweeps alone; the Optuna settings a search preset sets are ignored."""

    def __init__(self, max_batch_size: Optional[int] = None, **_optuna_settings: Any) -> None:
        super().__init__(max_batch_size=max_batch_size, params=None)
