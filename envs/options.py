"""The names of the env's options: what ``reward_type``, ``observation_type``,
``goal_frame``, ``collision`` and ``backend`` may be (docs/environments.md). Defined once, here; the
training configs and the analysis import them.
"""

from __future__ import annotations

from enum import Enum
from typing import Any


class RewardType(str, Enum):
    sparse = "sparse"
    dense = "dense"


class ObservationType(str, Enum):
    """In this order: their codes in envs.step (CONTINUOUS, DISCRETE, RAYCAST = 0, 1, 2)."""

    continuous = "continuous"
    discrete = "discrete"
    raycast = "raycast"


class GoalFrame(str, Enum):
    """In this order: their codes in envs.step (THESIS, RELATIVE, ABSOLUTE, START = 0, 1, 2, 3)."""

    thesis = "thesis"
    relative = "relative"
    absolute = "absolute"
    start = "start"


class CollisionMode(str, Enum):
    """What a blocked move does; in this order: their codes in envs.step (STAY, ADVANCE, SLIDE)."""

    stay = "stay"
    advance = "advance"
    slide = "slide"


class BackendName(str, Enum):
    octomap = "octomap"
    compiled = "compiled"


def names(options: type[Enum]) -> tuple[str, ...]:
    """The option names of ``options`` in their order: ``("thesis", "relative", "absolute", "start")``."""
    return tuple(str(option.value) for option in options)


def choice(value: Any, name: str, options: type[Enum]) -> str:
    """``value`` as a plain string if it names one of ``options``; else a ValueError naming ``name``."""
    value = value.value if isinstance(value, Enum) else value
    if value not in names(options):
        raise ValueError(f"{name} must be one of {names(options)}, got {value!r}")
    return str(value)
