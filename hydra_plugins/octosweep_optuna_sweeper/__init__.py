"""An Optuna sweeper for Hydra (``hydra/sweeper=optuna``), built on Optuna >= 4.

Hydra imports every public module under ``hydra_plugins`` at start: ``config`` registers the
config with Hydra's ConfigStore (and ``hydra/sweeper=grid``, Hydra's basic sweeper taking the
Optuna settings, which runs a search's validation: octosweep/validate.py) and
``optuna_sweeper`` holds the thin Sweeper classes; the
modules whose names start with ``_`` (the sweeper itself, its sampler, search space and
outputs) are imported only when a sweep runs.
"""
