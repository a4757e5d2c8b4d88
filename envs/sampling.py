"""Where episodes start and end: uniform boxes checked for free space, or pairs drawn
from the free, connected space of a map ("auto").
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import octomap
from scipy import ndimage

from envs.query import CompiledBackend
from envs.world import OctreeWorld


def checked_range(value: Any, name: str, world: OctreeWorld) -> np.ndarray:
    """A start/goal range as (2, 3) min/max, after checking that all of it is free and known."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a point (3,) or a box (2, 3), got {value!r}") from None
    if array.shape == (3,):
        array = np.stack([array, array])
    if array.shape != (2, 3) or not np.isfinite(array).all():
        raise ValueError(f"{name} must be a point (3,) or a box (2, 3) of finite numbers, got shape {array.shape}")
    if (array[0] > array[1]).any():
        raise ValueError(f"{name} must have min <= max in every axis, got {array.tolist()}")
    if not world.inside(array).all():
        raise ValueError(f"{name} {array.tolist()} lies outside the map bounds {world.bounds.tolist()}")
    if not world.is_free(world.cell_centres(array[0], array[1])).all():
        raise ValueError(f"{name} {array.tolist()} touches occupied or unknown space at depth {world.depth}")
    return array


class RangeSampler:
    """Start and goal drawn uniformly from two boxes (a point is a box of size 0)."""

    def __init__(self, world: OctreeWorld, start_range: Any, goal_range: Any) -> None:
        self.start_range = checked_range(start_range, "start_range", world)
        self.goal_range = checked_range(goal_range, "goal_range", world)
        # Start and goal in one draw: low + (high - low) * U[0, 1) is what rng.uniform
        # computes, so this gives the same numbers as uniform(*start_range), uniform(*goal_range).
        self._low = np.concatenate([self.start_range[0], self.goal_range[0]])
        self._span = np.concatenate([self.start_range[1] - self.start_range[0],
                                     self.goal_range[1] - self.goal_range[0]])

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        both = self._low + self._span * rng.random(6)
        return both[:3], both[3:]


def free_components(world: OctreeWorld) -> tuple[np.ndarray, np.ndarray]:
    """Centres of all free query-depth voxels in the map, and their 6-connected component labels.

    Moving between face neighbours only touches those two voxels, so voxels of one
    component are joined by collision-free paths.
    """
    centres = world.cell_centres(world.bounds[0], world.bounds[1])
    shape = tuple(len(np.unique(centres[:, a])) for a in range(3))
    free = world.is_free(centres).reshape(shape)
    labels, _ = ndimage.label(free)  # default structure: face connectivity
    return centres, labels.reshape(-1)


@functools.lru_cache(maxsize=8)
def _largest_free_component(tree: octomap.OcTree, depth: int, backend: str) -> np.ndarray:
    """Voxel centres of the largest free component; cached, since every env on a map needs it."""
    centres, labels = free_components(OctreeWorld(tree, depth, 0, backend))
    if labels.max() == 0:
        raise ValueError("map has no free known space at the query depth to sample start and goal from")
    largest = np.argmax(np.bincount(labels)[1:]) + 1
    cells = centres[labels == largest]
    cells.flags.writeable = False  # shared by every sampler on this map
    return cells


class FreeSpaceSampler:
    """Start and goal at voxel centres of the largest free component, ``min_distance`` apart."""

    def __init__(self, world: OctreeWorld, min_distance: float = 0.0) -> None:
        if not np.isfinite(min_distance) or min_distance < 0:
            raise ValueError(f"min_distance must be >= 0, got {min_distance!r}")
        backend = "compiled" if isinstance(world.backend, CompiledBackend) else "octomap"
        self.cells = _largest_free_component(world.tree, world.depth, backend)
        self.min_distance = float(min_distance)
        extent = self.cells.max(axis=0) - self.cells.min(axis=0)
        if np.linalg.norm(extent) < self.min_distance:
            raise ValueError(f"min_distance {min_distance} exceeds the extent of the free space")

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        while True:  # a start with no far-enough goal is redrawn (rare: only at the middle)
            start = self.cells[rng.integers(len(self.cells))]
            if self.min_distance == 0:  # every cell is far enough: skip the distances, same draws
                return start.copy(), self.cells[rng.integers(len(self.cells))].copy()
            far = np.flatnonzero(np.linalg.norm(self.cells - start, axis=1) >= self.min_distance)
            if len(far):
                return start.copy(), self.cells[far[rng.integers(len(far))]].copy()
