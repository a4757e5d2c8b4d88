"""octosweep: experiment orchestration for HER agents navigating OctoMap octrees.

Read in this order: ``conf/`` (what a run is) -> ``config`` (its schema) -> ``app`` (one
Hydra job) -> ``trainer`` (the thesis's epoch/cycle protocol) -> ``agents`` (DDPG/TD3/SAC +
HER) -> ``rundir`` (what a run leaves behind) -> ``evaluate`` (episodes for the analysis).
"""

__version__ = "0.1.0"
