"""Octree trajectory plots as docs/environments.md, Metrics, describes them (thesis 4.2.1, figs. 4.3-4.11).

Three 2D projections, along x, y and z. Each pixel is a voxel column at the env's query
depth; its red shade is the mean occupancy probability along the projected axis. Unknown
space (no node: outside the scanned map) counts as occupancy 1, the convention of the
observation and collision test (docs/environments.md, Observation and Collisions), which
also matches the thesis's plots (red outside the walls, its remark on "white pixels outside
walls"). Start: blue circle, goal: green circle, each step: a blue line ending in a cross, a
collision: a large red cross at the position the move was tried from, the max step size: a
red square around the agent. The drawn extent is the path's neighbourhood (its bounding
box plus a margin: neighbourhood_margin), not the whole map, so a short path in a large map
is not a few pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import octomap
import pandas as pd
from matplotlib.patches import Rectangle

from analysis.figures import Figure, plt

AXIS_NAMES = ("x", "y", "z")
# Voxels of map kept around the path's bounding box (beyond the max step size): enough to
# show the walls the agent met without shrinking the path back to a few pixels.
MARGIN_VOXELS = 4


@dataclass
class Occupancy:
    """Occupancy probabilities of a voxel grid at one query depth.

    grid: (nx, ny, nz), lower: metric corner of voxel (0, 0, 0), voxel: edge length,
    known: (nx, ny, nz) True where a node exists (None: all known), threshold: the tree's
    occupancy threshold (above it a voxel is occupied).
    """

    grid: np.ndarray
    lower: np.ndarray
    voxel: float
    known: np.ndarray | None = None
    threshold: float = 0.5

    @property
    def upper(self) -> np.ndarray:
        return self.lower + self.voxel * np.array(self.grid.shape)

    def centres(self) -> np.ndarray:
        """(nx, ny, nz, 3) voxel centres."""
        axes = [self.lower[i] + self.voxel * (np.arange(n) + 0.5) for i, n in enumerate(self.grid.shape)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def occupied(self) -> np.ndarray:
        """(nx, ny, nz) True where a known voxel is above the occupancy threshold (unknown is not drawn as a wall)."""
        known = np.ones(self.grid.shape, bool) if self.known is None else self.known
        return known & (self.grid > self.threshold)

    def crop(self, bounds: np.ndarray) -> Occupancy:
        """The voxels that overlap bounds ((2, 3) min/max), at least one per axis; the grid stays aligned."""
        bounds = np.asarray(bounds, dtype=float)
        shape = np.array(self.grid.shape)
        start = np.clip(np.floor((bounds[0] - self.lower) / self.voxel + 1e-9).astype(int), 0, shape - 1)
        stop = np.clip(np.ceil((bounds[1] - self.lower) / self.voxel - 1e-9).astype(int), start + 1, shape)
        index = tuple(slice(a, b) for a, b in zip(start, stop, strict=True))
        known = None if self.known is None else self.known[index]
        return Occupancy(self.grid[index], self.lower + start * self.voxel, self.voxel, known, self.threshold)


def voxel_grid(bounds: np.ndarray, voxel: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """The grid of query-depth voxels covering bounds ((2, 3) min/max): (lower corner, shape).

    OctoMap's voxels at every depth are aligned to multiples of their edge, so the grid is too.
    """
    bounds = np.asarray(bounds, dtype=float)
    lower = np.floor(bounds[0] / voxel + 1e-9) * voxel
    upper = np.ceil(bounds[1] / voxel - 1e-9) * voxel
    shape = tuple(int(n) for n in np.round((upper - lower) / voxel))
    return lower, shape


def occupancy_grid(tree: octomap.OcTree, depth: int, bounds: np.ndarray, unknown: float = 1.0) -> Occupancy:
    """Each query-depth voxel's occupancy probability (``unknown`` where no node exists)."""
    voxel = tree.getResolution() * 2 ** (tree.getTreeDepth() - depth)
    lower, shape = voxel_grid(bounds, voxel)
    occupancy = Occupancy(np.empty(shape), lower, voxel, np.ones(shape, bool), float(tree.getOccupancyThres()))
    flat, known = occupancy.grid.reshape(-1), occupancy.known.reshape(-1)
    for i, centre in enumerate(occupancy.centres().reshape(-1, 3)):
        node = tree.search(centre, depth)
        try:
            flat[i] = node.getOccupancy()
        except octomap.NullPointerException:  # the binding's NULL node: unknown space
            flat[i], known[i] = unknown, False
    return occupancy


def neighbourhood_margin(voxel: float, max_step_size: float) -> float:
    """Metres of map kept around a path's bounding box: the max step square plus MARGIN_VOXELS voxels."""
    return max_step_size + MARGIN_VOXELS * voxel


def path_bounds(episode: pd.DataFrame, margin: float = 0.0) -> np.ndarray:
    """(2, 3) min/max of an episode's positions, attempted targets and goal, widened by margin."""
    path = trajectory(episode)
    points = np.vstack([path["before"], path["targets"], path["goal"][None]])
    return np.stack([points.min(axis=0) - margin, points.max(axis=0) + margin])


def env_occupancy(env, around: pd.DataFrame | None = None) -> Occupancy:
    """occupancy_grid of a gymnasium env of the envs package (its map, query depth, bounds);
    with ``around`` (an episode) only its neighbourhood within the map, which is what is
    drawn and spares querying every voxel of a large map."""
    base = env.unwrapped
    bounds = np.asarray(base.bounds, dtype=float)
    if around is not None:
        voxel = base.tree.getResolution() * 2 ** (base.tree.getTreeDepth() - base.depth)
        near = path_bounds(around, neighbourhood_margin(voxel, float(base.max_step_size)))
        lower, upper = np.maximum(near[0], bounds[0]), np.minimum(near[1], bounds[1])
        if (upper > lower).all():  # a path outside the map (a broken run) keeps the whole map
            bounds = np.stack([lower, upper])
    return occupancy_grid(base.tree, base.depth, bounds)


def trajectory(episode: pd.DataFrame) -> dict[str, np.ndarray]:
    """One episode's rows -> positions before each step, the attempted targets, collision
    flags, the goal and the final position (the agent does not move on a collision)."""
    ep = episode.sort_values("t")
    before = ep[["x", "y", "z"]].to_numpy(float)
    targets = before + ep[["ax", "ay", "az"]].to_numpy(float)
    collided = ep["collision"].to_numpy(bool)
    final = before[-1] if collided[-1] else targets[-1]
    return {
        "before": before,
        "targets": targets,
        "collided": collided,
        "goal": ep[["goal_x", "goal_y", "goal_z"]].to_numpy(float)[0],
        "final": final,
    }


def plot_octree_episode(occupancy: Occupancy, episode: pd.DataFrame, max_step_size: float, title: str = "") -> Figure:
    """The three projections of one episode. Artists carry labels for reading them back:
    'start', 'goal', 'step' (one line per moved step), 'collision' (one marker per
    collision), and the patch 'max step'. The image of panel k is the mean along axis k of
    the occupancy cropped to the path's neighbourhood (path_bounds, neighbourhood_margin)."""
    path = trajectory(episode)
    occupancy = occupancy.crop(path_bounds(episode, neighbourhood_margin(occupancy.voxel, max_step_size)))
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    for k, ax in enumerate(axes):
        u, v = [i for i in range(3) if i != k]  # the two axes that remain after projecting k
        image = occupancy.grid.mean(axis=k)  # (n_u, n_v)
        extent = (occupancy.lower[u], occupancy.upper[u], occupancy.lower[v], occupancy.upper[v])
        ax.imshow(image.T, origin="lower", extent=extent, cmap="Reds", vmin=0.0, vmax=1.0, interpolation="nearest")
        for before, target, collided in zip(path["before"], path["targets"], path["collided"], strict=True):
            if collided:
                ax.plot(before[u], before[v], "x", color="red", markersize=16, markeredgewidth=3, label="collision")
            else:
                ax.plot([before[u], target[u]], [before[v], target[v]], "-x", color="blue", markersize=7, label="step")
        ax.plot(
            *path["before"][0][[u, v]],
            "o",
            color="blue",
            markersize=10,
            fillstyle="none",
            markeredgewidth=2,
            label="start",
        )
        ax.plot(
            *path["goal"][[u, v]], "o", color="green", markersize=10, fillstyle="none", markeredgewidth=2, label="goal"
        )
        agent = path["final"]
        ax.add_patch(
            Rectangle(
                (agent[u] - max_step_size, agent[v] - max_step_size),
                2 * max_step_size,
                2 * max_step_size,
                fill=False,
                edgecolor="red",
                linewidth=1.2,
                label="max step",
            )
        )
        ax.set(title=f"projected along {AXIS_NAMES[k]}", xlabel=f"{AXIS_NAMES[u]} [m]", ylabel=f"{AXIS_NAMES[v]} [m]")
        ax.set_aspect("equal")
    if title:
        fig.suptitle(title, fontsize="medium")
    # Fixed margins: tight_layout measured every tick label for this one figure size, an
    # eighth of a second per plot (about a sixth of a quick sweep's report).
    fig.subplots_adjust(left=0.05, right=0.99, bottom=0.11, top=0.86 if title else 0.92, wspace=0.28)
    return fig
