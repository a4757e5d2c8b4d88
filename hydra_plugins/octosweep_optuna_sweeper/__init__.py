"""An Optuna sweeper for Hydra (``hydra/sweeper=optuna``), built on Optuna >= 4.

Hydra imports every module under ``hydra_plugins``: ``config`` registers the config with
Hydra's ConfigStore and ``optuna_sweeper`` holds the Sweeper class.
"""
