"""An octree read at one query depth: the observation pattern, segment collisions and
free-space tests, all on batches of positions.

Single and vector environments both use this class, so they share one implementation of
what the agent sees and where it may move.
"""

from __future__ import annotations

import itertools

import numpy as np
import octomap

from envs.query import make_backend
from envs.raycast import rays_exit
from envs.step import observation_values

# cell_centres lists voxels one by one; envs.freespace answers whole-map questions without that.
MAX_LISTED_CELLS = 5_000_000

# The thesis's order: product((0, -1, 1), repeat=3) without the leading (0, 0, 0).
DIRECTIONS = np.array(list(itertools.product((0, -1, 1), repeat=3))[1:], dtype=np.float64)


class OctreeWorld:
    """What a tree looks like to the agent at query depth ``depth``."""

    def __init__(
        self, tree: octomap.OcTree, depth: int | None, visual_range: int, backend: str, step_levels: int = 0
    ) -> None:
        tree_depth = int(tree.getTreeDepth())
        depth = tree_depth if depth is None else depth
        if not isinstance(depth, (int, np.integer)) or not 1 <= depth <= tree_depth:
            raise ValueError(f"depth must be an integer in 1..{tree_depth} (the tree depth), got {depth!r}")
        if not isinstance(visual_range, (int, np.integer)) or visual_range < 0:
            raise ValueError(f"visual_range must be an integer >= 0, got {visual_range!r}")
        if visual_range > depth:
            # Layer i reads depth - i, and OctoMap treats depth 0 as "finest".
            raise ValueError(f"visual_range must be <= depth ({depth}), got {visual_range}")
        if isinstance(step_levels, bool) or not isinstance(step_levels, (int, np.integer)) or step_levels < 0:
            raise ValueError(f"step_levels must be a whole number >= 0, got {step_levels!r}")
        most = depth - max(visual_range, 1)  # the observation's outer layer, step_levels depths up, is depth 1
        if step_levels > most:
            raise ValueError(f"step_levels must be <= depth - max(visual_range, 1) = {most}, got {step_levels}")
        if tree.getRoot() is None:
            raise ValueError("map is empty (the tree has no nodes)")
        self.tree = tree
        self.depth = int(depth)
        self.visual_range = int(visual_range)
        self.voxel_size = float(tree.getResolution()) * 2 ** (tree_depth - self.depth)
        self.bounds = np.array([tree.getMetricMin(), tree.getMetricMax()], dtype=np.float64)
        self.occupancy_threshold_log = np.float32(tree.getOccupancyThresLog())
        # Layer i: voxel edge r * 2**i read at depth d - i, offset r * 1 (i = 0) or r * (2**i + 0.5).
        magnitudes = [self.voxel_size * (1.0 if i == 0 else 2**i + 0.5) for i in range(self.visual_range)]
        self.offsets = np.ascontiguousarray(
            np.concatenate([DIRECTIONS * m for m in magnitudes]) if magnitudes else np.zeros((0, 3))
        )
        self.offset_layer = np.repeat(np.arange(self.visual_range, dtype=np.int64), len(DIRECTIONS))
        # Scale-invariant stepping reads the layers step_levels depths coarser too (layer i: depth d - i).
        self.step_levels = int(step_levels)
        layers = max(self.visual_range, 1) + self.step_levels
        self.backend = make_backend(backend, tree, [self.depth - i for i in range(layers)])

    def scale_levels(self, positions: np.ndarray) -> np.ndarray:
        """(n,) int64: how many depths above the query depth, up to ``step_levels``, the node
        at each position is free (known, below the occupancy threshold; OctoMap's inner nodes
        hold their children's maximum): the level of scale-invariant stepping there."""
        positions = np.atleast_2d(np.asarray(positions, dtype=np.float64))
        levels = np.zeros(len(positions), dtype=np.int64)
        going = np.ones(len(positions), dtype=bool)
        for level in range(1, self.step_levels + 1):
            free = self.backend.logodds(positions, self.depth - level) < self.occupancy_threshold_log
            going &= free
            levels += going
        return levels

    def observe(self, positions: np.ndarray, observation_type: str, level: int = 0) -> np.ndarray:
        """(n, 26 * visual_range) float32: occupancy (continuous) or occupied flag (discrete), 1 = no node.
        ``level``: the pattern ``2**level`` times larger, read ``level`` depths coarser."""
        offsets = self.offsets * float(2**level)
        logodds = self.backend.sample(positions, offsets, self.offset_layer + level)
        return observation_values(logodds, observation_type == "discrete", self.occupancy_threshold_log)

    def ray_fractions(self, positions: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        """(n, m) float64: the fraction t in [0, 1] of ray ``positions[i] + t * vectors[j]`` that
        lies in free, known voxels of the query depth and inside the map's bounds."""
        positions = np.ascontiguousarray(np.atleast_2d(positions), dtype=np.float64)
        vectors = np.ascontiguousarray(vectors, dtype=np.float64)
        return np.minimum(self.backend.ray_fractions(positions, vectors), rays_exit(positions, vectors, self.bounds))

    def inside(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: inside the map's metric bounds."""
        return ((points >= self.bounds[0]) & (points <= self.bounds[1])).all(axis=-1)

    def collides(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(n,) bool: the segment leaves the map or touches an occupied or unknown voxel."""
        starts, ends = np.atleast_2d(starts), np.atleast_2d(ends)
        out = ~(self.inside(starts) & self.inside(ends))  # the box is convex: ends suffice
        check = ~out
        if check.any():
            out[check] = self.backend.blocked(starts[check], ends[check])
        return out

    def is_free(self, points: np.ndarray) -> np.ndarray:
        """(n,) bool: inside the map and free and known at the query depth."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        values = self.backend.logodds(points, self.depth)
        return self.inside(points) & (values < self.occupancy_threshold_log)

    def cell_centres(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """Centres of the query-depth voxels that the box [low, high] touches, (n, 3)."""
        info = self.backend.info
        shift = info.tree_depth - self.depth
        first = (np.floor(low * info.inv_res).astype(np.int64) + info.max_val) >> shift
        last = (np.floor(high * info.inv_res).astype(np.int64) + info.max_val) >> shift
        count = int(np.prod(last - first + 1))
        if count > MAX_LISTED_CELLS:  # 24 bytes of centre per voxel
            raise ValueError(
                f"range {low.tolist()}..{high.tolist()} spans {count:,} voxels at depth {self.depth}, "
                f"more than the {MAX_LISTED_CELLS:,} listed at once: use a smaller range or a coarser "
                "depth"
            )
        axes = [np.arange(a, b + 1) for a, b in zip(first, last, strict=True)]
        cells = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        return info.cell_centres(cells, self.depth)
