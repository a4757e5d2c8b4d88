"""Registration of the thesis's tasks (docs/environments.md, Tasks) in gymnasium's namespace ``octree``.

Every kwarg is plain data so that Hydra configs can store and override it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym

ENTRY_POINT = "envs.octree_env:OctreeEnv"
VECTOR_ENTRY_POINT = "envs.vector_env:OctreeVectorEnv"

_ROOM = {"type": "room", "resolution": 1.0, "size": [20.0, 10.0, 10.0], "origin": [0.0, 0.0, 0.0]}
_WALL_ROOM = {**_ROOM, "wall_range": [[-1.0, -4.0, -4.0], [1.0, 4.0, 4.0]]}
_ACROSS = {"start_range": [-7.5, 0.0, 0.0], "goal_range": [7.5, 0.0, 0.0]}
_COMMON = {"distance_threshold": 0.5, "reward_type": "sparse", "observation_type": "continuous"}

# Office-v0 on geb079 at depth 14 (0.32 m voxels): a voxel centre in the corridor and one
# in a room on its +y side, both free and known and joined by free voxels (tests/test_envs_tasks.py
# checks the path with a breadth-first search).
OFFICE_START = [2.08, -0.16, 1.12]
OFFICE_GOAL = [3.04, 4.96, 1.12]
_OFFICE = {**_COMMON, "map": "geb079.bt", "depth": 14, "max_step_size": 1.0, "visual_range": 5}


def _tasks() -> dict[str, tuple[int, dict[str, Any]]]:
    """id (without namespace) -> (max_episode_steps, kwargs)."""
    tasks: dict[str, tuple[int, dict[str, Any]]] = {}
    for reward_type in ("sparse", "dense"):
        for observation_type in ("discrete", "continuous"):
            tasks[f"RandomDirection{reward_type.title()}{observation_type.title()}-v0"] = (
                2,
                {
                    **_COMMON,
                    "map": {**_ROOM, "size": [5.0, 5.0, 5.0]},
                    "max_step_size": 1.0,
                    "visual_range": 1,
                    "start_range": [0.0, 0.0, 0.0],
                    "goal_range": [[-2.0, -2.0, -2.0], [2.0, 2.0, 2.0]],
                    "reward_type": reward_type,
                    "observation_type": observation_type,
                },
            )
    tasks["EmptyDeterministic-v0"] = (200, {**_COMMON, "map": _ROOM, "visual_range": 1, **_ACROSS})
    tasks["EmptyRandomized-v0"] = (
        200,
        {
            **_COMMON,
            "map": _ROOM,
            "visual_range": 1,
            "max_step_size": 3.5,
            "start_range": [[-8.0, -4.0, -4.0], [-7.0, 4.0, 4.0]],
            "goal_range": [[7.0, -4.0, -4.0], [8.0, 4.0, 4.0]],
        },
    )
    for name, visual_range in (("WallBlind", 0), ("WallNear", 1), ("WallFar", 3)):
        tasks[f"{name}-v0"] = (200, {**_COMMON, "map": _WALL_ROOM, "visual_range": visual_range, **_ACROSS})
    tasks["Office-v0"] = (1000, {**_OFFICE, "start_range": OFFICE_START, "goal_range": OFFICE_GOAL})
    tasks["OfficeRandomized-v0"] = (1000, {**_OFFICE, "start_range": "auto", "goal_range": "auto", "min_distance": 5.0})
    # A generated building (envs.generated): map={"type": "building", "seed": N}; a list of
    # seeds puts several side by side, each episode in one of them.
    tasks["Building-v0"] = (
        200,
        {
            **_COMMON,
            "map": {"type": "building", "seed": 0},
            "visual_range": 1,
            "start_range": "auto",
            "goal_range": "auto",
            "min_distance": 3.0,
            "components": "all",
        },
    )
    # Any map file: pass map=..., and explicit ranges or "auto" (the defaults).
    tasks["Map-v0"] = (
        1000,
        {**_COMMON, "map": "geb079.bt", "visual_range": 1, "start_range": "auto", "goal_range": "auto"},
    )
    return tasks


TASK_IDS: list[str] = [f"octree/{name}" for name in _tasks()]


def register_tasks() -> None:
    """Register every task (idempotent: re-importing does not warn)."""
    for name, (steps, kwargs) in _tasks().items():
        env_id = f"octree/{name}"
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=ENTRY_POINT,
            vector_entry_point=VECTOR_ENTRY_POINT,
            max_episode_steps=steps,
            reward_threshold=0.0,
            kwargs=kwargs,
        )
