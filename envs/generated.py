"""Generated buildings: seeded indoor maps as real OctoMap trees, for policies that must fly
maps they never saw (thesis 5.4.5).

A building is a grid of rooms of drawn sizes, one storey high, walled one voxel thick, with
a floor and a ceiling. Every room is reachable: the doorways of a random spanning tree of the
room grid are always cut, and each other pair of neighbouring rooms gets one with probability
``extra_doors``. Boxes (on the floor, up to most of the height) and pillars (floor to
ceiling) clutter the rooms, kept ``door_width`` away from the walls, so that they never close
a doorway nor cut a room in two. Inside the outer walls every voxel is known, free or
occupied; outside, the tree has no nodes (unknown).

The same parameters always give the same tree, so a seed names a map: train and test maps
are drawn from disjoint seeds. A list of seeds gives one tree with those buildings side by
side, unknown space between them, for training on many maps at once: with
``components="all"`` every episode starts in one of them, drawn by its free volume, and
ends in the same one. As a map description (``envs.maps``):
``{"type": "building", "seed": 3, "rooms": [3, 2], ...}`` with the keys of ``make_building``,
or ``"seed": [0, 1, 2, 3]``.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import octomap

# Voxels a building may hold: its dense grid is built in memory (a bool per voxel) and every
# voxel is a call into OctoMap's updateNodes.
MAX_BUILDING_VOXELS = 4_000_000
# Buildings of a list of seeds: at most this many, this many unknown voxels apart.
MAX_BUILDINGS = 256
GAP_VOXELS = 4
BUILDING_KEYS = ("seed", "rooms", "room_size", "height", "resolution", "door_width", "extra_doors", "boxes", "pillars")


def _cells(length: float, resolution: float) -> int:
    return max(int(round(length / resolution)), 1)


def _range(value: Sequence[float], name: str, integer: bool = False) -> tuple:
    """A [low, high] pair of numbers, low <= high (non-negative integers if ``integer``)."""
    pair = tuple(value) if isinstance(value, (list, tuple)) else ()
    if len(pair) != 2 or not all(isinstance(v, (int, float)) and np.isfinite(v) and v >= 0 for v in pair):
        raise ValueError(f"map: {name} must be [low, high], two numbers >= 0, got {value!r}")
    if pair[0] > pair[1] or (integer and not all(float(v).is_integer() for v in pair)):
        raise ValueError(f"map: {name} must be [low, high] with low <= high{' (whole numbers)' if integer else ''}")
    return tuple(int(v) for v in pair) if integer else tuple(float(v) for v in pair)


def _spanning_doors(rng: np.random.Generator, nx: int, ny: int) -> set[tuple[int, int, int]]:
    """Doorways (axis, i, j) of a random spanning tree of the room grid, by a randomised depth-first walk.

    (0, i, j) joins rooms (i, j) and (i + 1, j); (1, i, j) joins (i, j) and (i, j + 1).
    """
    seen = np.zeros((nx, ny), dtype=bool)
    start = (int(rng.integers(nx)), int(rng.integers(ny)))
    stack, doors = [start], set()
    seen[start] = True
    while stack:
        i, j = stack[-1]
        options = [(a, di, dj) for a, di, dj in ((0, 1, 0), (0, -1, 0), (1, 0, 1), (1, 0, -1))
                   if 0 <= i + di < nx and 0 <= j + dj < ny and not seen[i + di, j + dj]]  # fmt: skip
        if not options:
            stack.pop()
            continue
        axis, di, dj = options[rng.integers(len(options))]
        doors.add((axis, min(i, i + di), min(j, j + dj)))
        seen[i + di, j + dj] = True
        stack.append((i + di, j + dj))
    return doors


@dataclass(frozen=True)
class Layout:
    """What every building of a map is drawn from, its seed aside: ``make_building``'s keys, checked."""

    rooms: tuple[int, int]
    room_size: tuple[float, float]
    height: float
    resolution: float
    door_width: float
    extra_doors: float
    boxes: tuple[int, int]
    pillars: tuple[int, int]


def _floor_plan(rng: np.random.Generator, layout: Layout) -> np.ndarray:
    """The building as a dense (X, Y, Z) bool grid of voxels, True = occupied, all of it known."""
    nx, ny = layout.rooms
    room_size, height, resolution = layout.room_size, layout.height, layout.resolution
    door_width, extra_doors, boxes, pillars = layout.door_width, layout.extra_doors, layout.boxes, layout.pillars
    widths = [_cells(rng.uniform(*room_size), resolution) for _ in range(nx)]
    depths = [_cells(rng.uniform(*room_size), resolution) for _ in range(ny)]
    # The index of each wall plane: walls one voxel thick between and around the rooms.
    xs = np.concatenate([[0], np.cumsum(np.array(widths) + 1)])
    ys = np.concatenate([[0], np.cumsum(np.array(depths) + 1)])
    storey = _cells(height, resolution)
    if (xs[-1] + 1) * (ys[-1] + 1) * (storey + 2) > MAX_BUILDING_VOXELS:
        raise ValueError(
            f"map: a building of {nx} x {ny} rooms of {room_size} m at {resolution:g} m holds more than "
            f"{MAX_BUILDING_VOXELS:,} voxels: use fewer or smaller rooms, or a coarser resolution"
        )
    occupied = np.zeros((xs[-1] + 1, ys[-1] + 1, storey + 2), dtype=bool)
    occupied[xs], occupied[:, ys], occupied[:, :, [0, -1]] = True, True, True
    door = _cells(door_width, resolution)
    door_top = 1 + min(storey, _cells(2.2, resolution))  # doorways 2.2 m high where the storey allows
    doors = _spanning_doors(rng, nx, ny)
    for axis, i, j in [(0, i, j) for i in range(nx - 1) for j in range(ny)] + [
        (1, i, j) for i in range(nx) for j in range(ny - 1)
    ]:
        if (axis, i, j) not in doors and rng.random() < extra_doors:
            doors.add((axis, i, j))
    for axis, i, j in sorted(doors):
        if axis == 0:  # in the wall plane x = xs[i + 1], along room row j
            span = depths[j]
            at = ys[j] + 1 + int(rng.integers(max(span - door, 0) + 1))
            occupied[xs[i + 1], at : at + min(door, span), 1:door_top] = False
        else:
            span = widths[i]
            at = xs[i] + 1 + int(rng.integers(max(span - door, 0) + 1))
            occupied[at : at + min(door, span), ys[j + 1], 1:door_top] = False
    # Clutter stays door_width clear of the walls: a free ring round every room keeps it whole.
    for i in range(nx):
        for j in range(ny):
            low = np.array([xs[i] + 1 + door, ys[j] + 1 + door])
            high = np.array([xs[i + 1] - door, ys[j + 1] - door])  # exclusive
            if (high - low < 1).any():
                continue
            for kind, count in (("box", boxes), ("pillar", pillars)):
                for _ in range(int(rng.integers(count[0], count[1] + 1))):
                    side = np.minimum(
                        [_cells(rng.uniform(0.4, 1.6) if kind == "box" else 0.4, resolution) for _ in range(2)],
                        high - low,
                    )
                    corner = low + [int(rng.integers(h - s + 1)) for s, h in zip(side, high - low, strict=True)]
                    top = 1 + (storey if kind == "pillar" else _cells(rng.uniform(0.3, 0.8) * height, resolution))
                    occupied[corner[0] : corner[0] + side[0], corner[1] : corner[1] + side[1], 1:top] = True
    return occupied


@functools.lru_cache(maxsize=32)
def _cached_building(seeds: tuple[int, ...], layout: Layout) -> octomap.OcTree:
    plans = [_floor_plan(np.random.default_rng(seed), layout) for seed in seeds]
    # Side by side on a square grid of cells as large as the largest plan and a gap, the whole
    # centred on the origin in x and y, floors at z = 0, voxel centres on OctoMap's grid.
    columns = int(np.ceil(np.sqrt(len(plans))))
    pitch = np.max([plan.shape[:2] for plan in plans], axis=0) + GAP_VOXELS
    rows = -(-len(plans) // columns)
    centre = np.array([columns * pitch[0] - GAP_VOXELS, rows * pitch[1] - GAP_VOXELS]) // 2
    tree = octomap.OcTree(layout.resolution)
    for value in (False, True):
        for k, plan in enumerate(plans):
            corner = np.array([*(np.array([k % columns, k // columns]) * pitch - centre), -1])
            cells = np.argwhere(plan == value)
            tree.updateNodes((cells + corner + 0.5) * layout.resolution, value, True)  # lazy: inner nodes once below
    tree.updateInnerOccupancy()
    return tree


def make_building(
    seed: int | Sequence[int],
    rooms: Sequence[int] = (3, 3),
    room_size: Sequence[float] = (3.0, 7.0),
    height: float = 3.0,
    resolution: float = 0.25,
    door_width: float = 1.25,
    extra_doors: float = 0.3,
    boxes: Sequence[int] = (0, 2),
    pillars: Sequence[int] = (0, 1),
) -> octomap.OcTree:
    """The building of generator seed ``seed`` (or the buildings of a list of seeds, side by
    side): ``rooms`` (nx, ny) rooms whose sizes are drawn
    from ``room_size`` metres per column and row, ``height`` metres high, at ``resolution``;
    doorways ``door_width`` wide (2.2 m high at most); per room, a number of ``boxes`` and of
    ``pillars`` drawn from each [low, high]. See the module docstring."""
    seeds = tuple(seed) if isinstance(seed, (list, tuple)) else (seed,)
    if not 1 <= len(seeds) <= MAX_BUILDINGS or not all(
        isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0 for s in seeds
    ):
        raise ValueError(
            f"map: seed must be a whole number >= 0 or a list of 1 to {MAX_BUILDINGS} of them, got {seed!r}"
        )
    pair = tuple(rooms) if isinstance(rooms, (list, tuple)) else ()
    if len(pair) != 2 or not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 1 for v in pair):
        raise ValueError(f"map: rooms must be [nx, ny], two whole numbers >= 1, got {rooms!r}")
    counts = (int(pair[0]), int(pair[1]))
    numbers = {"height": height, "resolution": resolution, "door_width": door_width}
    for name, value in numbers.items():
        if not isinstance(value, (int, float)) or not np.isfinite(value) or value <= 0:
            raise ValueError(f"map: {name} must be a positive number, got {value!r}")
    if not isinstance(extra_doors, (int, float)) or not 0 <= extra_doors <= 1:
        raise ValueError(f"map: extra_doors must be a probability in [0, 1], got {extra_doors!r}")
    sizes = _range(room_size, "room_size")
    if sizes[0] < float(door_width):
        raise ValueError(f"map: room_size must be at least door_width ({door_width}) wide, got {room_size!r}")
    layout = Layout(
        counts,
        sizes,
        float(height),
        float(resolution),
        float(door_width),
        float(extra_doors),
        _range(boxes, "boxes", integer=True),
        _range(pillars, "pillars", integer=True),
    )
    return _cached_building(tuple(int(s) for s in seeds), layout)
