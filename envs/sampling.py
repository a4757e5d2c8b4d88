"""Where episodes start and end: uniform boxes checked for free space, or pairs drawn
from the free, connected space of a map ("auto"); and goals pulled toward their start, for
a goal curriculum (:func:`pulled_goal`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.freespace import FreeSpace, free_space, voxel_in_box
from envs.world import OctreeWorld

# A goal is first drawn from the whole component this many times before the sampler
# narrows the draw to the voxels that can be far enough (a far goal is then likely).
QUICK_GOAL_TRIES = 32
# Starts tried before giving up on min_distance (the extent check does not prove a pair exists).
MAX_STARTS = 1000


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
    # Checked against the tree's free nodes, so a range costs what the map's size does, not
    # its volume. The voxels it touches: keys as OctoMap computes them, at the query depth.
    info = world.backend.info
    first, last = (np.floor(array * info.inv_res).astype(np.int64) + info.max_val) >> (info.tree_depth - world.depth)
    if not free_space(world.tree, world.depth).covers(first, last):
        raise ValueError(
            f"{name} {array.tolist()} touches occupied or unknown space at depth {world.depth}: "
            f"move {name} into free space, or use 'auto' ranges"
        )
    return array


def pulled_goal(world: OctreeWorld, start: np.ndarray, goal: np.ndarray, scale: float) -> np.ndarray:
    """The goal ``scale`` of the way from ``start`` to ``goal``: ``start + scale (goal - start)``
    where that point is free and known, else the free point of the segment nearest to it
    (points at most a voxel apart; ties go to the start's side). The start is free, so one
    always exists. No random draw: an episode's start and its task goal stay those of
    ``scale`` 1, which is ``goal`` itself."""
    if scale >= 1.0:
        return goal
    target = start + scale * (goal - start)
    if world.is_free(target)[0]:
        return target
    points = max(2, int(np.ceil(_distance(goal, start) / world.voxel_size)) + 1)
    fractions = np.linspace(0.0, 1.0, points)
    free = world.is_free(start + fractions[:, None] * (goal - start))
    fractions = np.where(free, fractions, np.inf)
    return start + fractions[np.argmin(np.abs(fractions - scale))] * (goal - start)


class RangeSampler:
    """Start and goal drawn uniformly from two boxes (a point is a box of size 0)."""

    def __init__(self, world: OctreeWorld, start_range: Any, goal_range: Any) -> None:
        self.start_range = checked_range(start_range, "start_range", world)
        self.goal_range = checked_range(goal_range, "goal_range", world)
        # Start and goal in one draw: low + (high - low) * U[0, 1) is what rng.uniform
        # computes, so this gives the same numbers as uniform(*start_range), uniform(*goal_range).
        self._low = np.concatenate([self.start_range[0], self.goal_range[0]])
        self._span = np.concatenate(
            [self.start_range[1] - self.start_range[0], self.goal_range[1] - self.goal_range[0]]
        )

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        both = self._low + self._span * rng.random(6)
        return both[:3], both[3:]


def free_components(world: OctreeWorld) -> tuple[np.ndarray, np.ndarray]:
    """Centres (n, 3) of every free query-depth voxel in the map and its face-connected component (1..m).

    Moving between face neighbours only touches those two voxels, so voxels of one
    component are joined by collision-free paths. This lists voxels one by one (for tests
    and plots of small maps); the sampler works on the free nodes instead.
    """
    space = free_space(world.tree, world.depth)
    volumes = space.volumes
    boxes = np.repeat(np.arange(len(volumes)), volumes)
    local = np.arange(len(boxes)) - np.repeat(np.cumsum(volumes) - volumes, volumes)
    return space.centres(voxel_in_box(space.lo[boxes], space.hi[boxes], local)), space.labels[boxes] + 1


def _distance(points: np.ndarray, start: np.ndarray | float) -> np.ndarray:
    """Straight-line distance of each point to ``start``: the one formula of this module, so
    that a box's nearest and farthest voxel and a drawn voxel are measured alike."""
    return np.sqrt(((points - start) ** 2).sum(axis=-1))


class _Boxes:
    """Boxes of voxel indices (``lo <= index < hi``) to draw voxels from, each voxel equally likely."""

    def __init__(
        self, space: FreeSpace, lo: np.ndarray, hi: np.ndarray, centres: tuple[np.ndarray, np.ndarray] | None = None
    ) -> None:
        self.space, self.lo, self.hi = space, lo.astype(np.int64), hi.astype(np.int64)
        self.volumes = np.prod(self.hi - self.lo, axis=1)
        self.ends = np.cumsum(self.volumes)
        # Per box, the centre of its first and of its last voxel: kept, since every far-goal search reads them.
        self.first, self.last = centres if centres is not None else (space.centres(self.lo), space.centres(self.hi - 1))

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """The centre (3,) of one voxel, drawn with one ``rng.integers`` call."""
        number = rng.integers(self.ends[-1])
        box = np.searchsorted(self.ends, number, side="right")
        local = number - (self.ends[box] - self.volumes[box])
        return self.space.centres(voxel_in_box(self.lo[box], self.hi[box], local))

    def subset(self, which: np.ndarray) -> _Boxes:
        return _Boxes(self.space, self.lo[which], self.hi[which], (self.first[which], self.last[which]))

    def halved(self) -> _Boxes:
        """Every box halved in each axis longer than one voxel (up to 8 pieces each)."""
        mid = self.lo + np.maximum((self.hi - self.lo) // 2, 1)
        corners = np.array([[(corner >> a) & 1 for a in range(3)] for corner in range(8)], dtype=bool)
        lo = np.concatenate([np.where(upper, mid, self.lo) for upper in corners])
        hi = np.concatenate([np.where(upper, self.hi, mid) for upper in corners])
        keep = (hi > lo).all(axis=1)
        return _Boxes(self.space, lo[keep], hi[keep])

    def __add__(self, other: _Boxes) -> _Boxes:
        joined = (
            np.concatenate([a, b])
            for a, b in ((self.lo, other.lo), (self.hi, other.hi), (self.first, other.first), (self.last, other.last))
        )
        lo, hi, first, last = joined
        return _Boxes(self.space, lo, hi, (first, last))


# Where "auto" ranges draw episodes: the map's largest free component, or every component
# (each episode in one: a map of several buildings with unknown space between them).
COMPONENTS = ("largest", "all")


class _Component:
    """One free component's voxels and the corners of their bounding box (centres of the extreme voxels)."""

    def __init__(self, voxels: _Boxes) -> None:
        self.voxels = voxels
        self.corners = np.array([voxels.first.min(axis=0), voxels.last.max(axis=0)])
        self.extent = float(np.linalg.norm(self.corners[1] - self.corners[0]))


def _component_boxes(labels: np.ndarray) -> list[np.ndarray]:
    """The indices of the free boxes of each component, in label order."""
    order = np.argsort(labels, kind="stable")
    return np.split(order, np.flatnonzero(np.diff(labels[order])) + 1) if len(labels) else [order]


class FreeSpaceSampler:
    """Start and goal at voxel centres of one free component, ``min_distance`` apart.

    ``components="largest"``: the start is uniform over the largest component's voxels.
    ``"all"``: uniform over the voxels of every component that is at least ``min_distance``
    across, and the goal lies in the start's component. The goal is uniform over the
    component's voxels at least ``min_distance`` from the start (a start with none is drawn
    again), every number from the ``rng`` given, so a seed gives the same pairs. The components
    come from the tree's free nodes (``envs.freespace``), computed once per map and depth and
    shared by every env.
    """

    def __init__(self, world: OctreeWorld, min_distance: float = 0.0, components: str = "largest") -> None:
        if not np.isfinite(min_distance) or min_distance < 0:
            raise ValueError(f"min_distance must be >= 0, got {min_distance!r}")
        if components not in COMPONENTS:
            raise ValueError(f"components must be one of {COMPONENTS}, got {components!r}")
        space = free_space(world.tree, world.depth)
        groups = [space.largest] if components == "largest" else _component_boxes(space.labels)
        if len(groups[0]) == 0:
            raise ValueError(
                f"map has no free, known space at depth {world.depth} to draw 'auto' start and goal "
                "from: pass explicit start_range and goal_range"
            )
        self.min_distance = float(min_distance)
        found = [_Component(_Boxes(space, space.lo[boxes], space.hi[boxes])) for boxes in groups]
        self.components = [c for c in found if c.extent >= self.min_distance]
        if not self.components:
            raise ValueError(
                f"min_distance {min_distance} exceeds the extent of the {components} free component"
                f"{'' if components == 'largest' else 's'} (at most {max(c.extent for c in found):.2f} m at depth "
                f"{world.depth}): lower min_distance"
            )
        self._ends = np.cumsum([c.voxels.ends[-1] for c in self.components])

    def sample(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        for _ in range(MAX_STARTS):
            # One component: no draw for it, so that "largest" draws as it always has.
            pick = (
                0 if len(self.components) == 1 else np.searchsorted(self._ends, rng.integers(self._ends[-1]), "right")
            )
            component = self.components[pick]
            start = component.voxels.draw(rng)
            if self.min_distance == 0:  # every voxel is far enough
                return start, component.voxels.draw(rng)
            goal = self._far_goal(component, start, rng)
            if goal is not None:
                return start, goal
        raise ValueError(
            f"min_distance {self.min_distance}: none of {MAX_STARTS} random starts has a goal that far "
            "in its free component: lower min_distance"
        )

    def _far_goal(self, component: _Component, start: np.ndarray, rng: np.random.Generator) -> np.ndarray | None:
        """A voxel centre of ``component`` uniform over those at least ``min_distance`` from ``start``;
        None if there is none."""
        for _ in range(QUICK_GOAL_TRIES):
            goal = component.voxels.draw(rng)
            if _distance(goal, start) >= self.min_distance:
                return goal
        # Few voxels are far enough: keep the boxes that hold one, halving those that also
        # hold nearer voxels until these are at most half of the volume left. Each drawn goal
        # is still tested, so the goal stays uniform over the far voxels.
        if _distance(np.abs(start - component.corners).max(axis=0), 0.0) < self.min_distance:
            return None  # even the far corner of the component's bounding box is too near
        boxes = component.voxels
        while True:
            nearest = _distance(np.maximum(np.maximum(boxes.first - start, start - boxes.last), 0), 0.0)
            farthest = _distance(np.maximum(np.abs(start - boxes.first), np.abs(start - boxes.last)), 0.0)
            some, every = farthest >= self.min_distance, nearest >= self.min_distance
            if not some.any():
                return None
            mixed = some & ~every
            if boxes.volumes[mixed].sum() <= boxes.volumes[every].sum():
                boxes = boxes.subset(some)
                break
            boxes = boxes.subset(every) + boxes.subset(mixed).halved()
        while True:  # at least half of these draws are far enough
            goal = boxes.draw(rng)
            if _distance(goal, start) >= self.min_distance:
                return goal
