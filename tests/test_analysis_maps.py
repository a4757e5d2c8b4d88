"""analysis: octree trajectory plots and the A* planner reference, on maps built here
(a tiny octomap.OcTree and a boolean voxel world) and on the envs package's own envs."""

from __future__ import annotations

import itertools

import numpy as np
import octomap
import pandas as pd
import pytest
from scipy.sparse import lil_matrix
from scipy.sparse.csgraph import dijkstra

from analysis.octree_plot import occupancy_grid, plot_octree_episode
from analysis.planner import VoxelPlanner, episode_summary, spl_terms


def tiny_room() -> octomap.OcTree:
    """A 4 x 2 x 2 m free box (1 m voxels) walled by occupied voxels, unknown beyond."""
    tree = octomap.OcTree(1.0)
    shell = [
        p
        for p in itertools.product(np.arange(-2.5, 3.0), np.arange(-1.5, 2.0), np.arange(-1.5, 2.0))
        if abs(p[0]) == 2.5 or abs(p[1]) == 1.5 or abs(p[2]) == 1.5
    ]
    tree.insertPointCloud(np.array(shell), np.zeros(3))
    return tree


def test_occupancy_grid_reads_the_tree_with_unknown_as_one() -> None:
    tree = tiny_room()
    occ = occupancy_grid(tree, 16, np.array([[-4.0, -2.0, -2.0], [4.0, 2.0, 2.0]]))
    assert occ.grid.shape == (8, 4, 4) and occ.voxel == 1.0
    assert occ.grid[4, 2, 2] == pytest.approx(tree.search(np.array([0.5, 0.5, 0.5]), 16).getOccupancy())
    assert occ.grid[4, 2, 2] < 0.5  # free inside
    assert occ.grid[6, 2, 2] > 0.5  # the wall at x = 2.5
    assert occ.grid[7, 2, 2] == 1.0  # beyond the wall: unknown
    coarse = occupancy_grid(tree, 15, np.array([[-4.0, -2.0, -2.0], [4.0, 2.0, 2.0]]))
    assert coarse.voxel == 2.0 and coarse.grid.shape == (4, 2, 2)


def test_octree_plot_draws_what_spec_7_says() -> None:
    tree = tiny_room()
    occ = occupancy_grid(tree, 16, np.array([[-3.0, -2.0, -2.0], [3.0, 2.0, 2.0]]))
    episode = pd.DataFrame(
        {
            "episode": 0,
            "t": [0, 1, 2],
            "x": [-1.5, -0.5, -0.5],
            "y": 0.5,
            "z": 0.5,
            "ax": [1.0, 5.0, 1.0],
            "ay": [0.0, 0.0, 0.5],
            "az": 0.0,
            "collision": [False, True, False],
            "goal_x": 1.5,
            "goal_y": 0.5,
            "goal_z": 0.5,
        }
    )
    fig = plot_octree_episode(occ, episode, max_step_size=1.0)
    for k, ax in enumerate(fig.axes[:3]):
        u, v = [i for i in range(3) if i != k]
        np.testing.assert_allclose(ax.images[0].get_array(), occ.grid.mean(axis=k).T)
        by_label = {}
        for line in ax.get_lines():
            by_label.setdefault(line.get_label(), []).append(np.column_stack([line.get_xdata(), line.get_ydata()]))
        start = np.array([-1.5, 0.5, 0.5])
        np.testing.assert_allclose(by_label["start"][0][0], start[[u, v]])
        np.testing.assert_allclose(by_label["goal"][0][0], np.array([1.5, 0.5, 0.5])[[u, v]])
        # two moves (blue lines ending at the target), one collision at where it was tried from
        assert len(by_label["step"]) == 2 and len(by_label["collision"]) == 1
        np.testing.assert_allclose(by_label["step"][1][1], np.array([0.5, 1.0, 0.5])[[u, v]])
        np.testing.assert_allclose(by_label["collision"][0][0], np.array([-0.5, 0.5, 0.5])[[u, v]])
        (square,) = [p for p in ax.patches if p.get_label() == "max step"]
        np.testing.assert_allclose(
            square.get_xy(), np.array([0.5, 1.0, 0.5])[[u, v]] - 1.0
        )  # around the final position
        assert square.get_width() == square.get_height() == 2.0


class GridWorld:
    """A boolean voxel world with a conservative segment test (touching a blocked voxel or
    leaving the grid collides), standing in for an env's map."""

    def __init__(self, free: np.ndarray, voxel: float = 1.0):
        self.free_cells, self.voxel_size = free, voxel
        self.bounds = np.array([np.zeros(3), np.array(free.shape) * voxel])

    def _free_at(self, points: np.ndarray) -> np.ndarray:
        cells = np.floor(points / self.voxel_size).astype(int)
        inside = ((cells >= 0) & (cells < self.free_cells.shape)).all(axis=1)
        out = np.zeros(len(points), bool)
        out[inside] = self.free_cells[tuple(cells[inside].T)]
        return out

    def is_free(self, points: np.ndarray) -> np.ndarray:
        return self._free_at(np.asarray(points, float))

    def collides(self, start: np.ndarray, end: np.ndarray) -> bool:
        samples = np.linspace(start, end, 201)  # odd: the midpoint, where diagonal moves touch corners
        corners = np.array(list(itertools.product((-1e-6, 1e-6), repeat=3)))
        return not self._free_at((samples[:, None, :] + corners).reshape(-1, 3)).all()


def u_corridor() -> GridWorld:
    free = np.ones((3, 3, 1), bool)
    free[1, 0:2, 0] = False  # the bottom of the U is blocked: the path goes over the top
    return GridWorld(free)


def test_planner_shortest_path_by_hand() -> None:
    planner = VoxelPlanner(u_corridor())
    start, goal = np.array([0.5, 0.5, 0.5]), np.array([2.5, 0.5, 0.5])
    assert planner.path_length(start, goal) == pytest.approx(6.0)  # up, across, down: no corner cutting
    assert planner.path_length(start, np.array([0.5, 2.5, 0.5])) == pytest.approx(2.0)  # straight line
    closed = u_corridor()
    closed.free_cells[1, 2, 0] = False
    assert VoxelPlanner(closed).path_length(start, goal) == np.inf


def test_planner_matches_dijkstra_on_a_random_world() -> None:
    rng = np.random.default_rng(0)
    free = rng.random((6, 5, 3)) > 0.3
    free[0, 0, 0] = free[5, 4, 2] = True
    world = GridWorld(free)
    planner = VoxelPlanner(world)
    centres = planner.centres.reshape(-1, 3)
    n = len(centres)
    graph = lil_matrix((n, n))
    flat_free = free.reshape(-1)
    for i, j in itertools.combinations(np.flatnonzero(flat_free), 2):
        gap = np.abs(centres[i] - centres[j])
        if gap.max() <= 1.0 and not world.collides(centres[i], centres[j]):
            graph[i, j] = graph[j, i] = np.linalg.norm(gap)
    start, goal = centres[0], centres[-1]
    expected = dijkstra(graph.tocsr(), indices=0)[n - 1]
    assert planner.path_length(start, goal) == pytest.approx(expected)


def test_spl_by_hand() -> None:
    rows = []
    for episode, (offsets, collided, success) in enumerate(
        [
            ([(3.0, 0, 0), (3.0, 0, 0), (2.0, 0, 0)], [False, True, False], True),  # moved 5
            ([(1.0, 0, 0)], [False], False),
            ([(2.0, 0, 0)], [False], True),  # moved 2 < l: efficiency 1
        ]
    ):
        for t, (offset, c) in enumerate(zip(offsets, collided, strict=True)):
            rows.append(
                dict(
                    run="r",
                    episode=episode,
                    t=t,
                    x=0.0,
                    y=0.0,
                    z=0.0,
                    ax=offset[0],
                    ay=0.0,
                    az=0.0,
                    goal_x=4.0,
                    goal_y=0.0,
                    goal_z=0.0,
                    collision=c,
                    success=success and t == len(offsets) - 1,
                )
            )
    summary = episode_summary(pd.DataFrame(rows))
    np.testing.assert_allclose(summary["agent_length"], [5.0, 1.0, 2.0])
    terms = spl_terms(summary, np.array([4.0, 4.0, 4.0]), 0.5)
    np.testing.assert_allclose(terms["spl_term"], [3.5 / 5.0, 0.0, 1.0])
    assert terms["solvable"].all()


def test_planner_on_the_envs_own_room_tasks() -> None:
    pytest.importorskip("envs", reason="the envs package is not importable yet")
    import gymnasium

    empty = gymnasium.make("octree/EmptyDeterministic-v0").unwrapped
    start, goal = np.array([-7.5, 0.0, 0.0]), np.array([7.5, 0.0, 0.0])
    assert VoxelPlanner(empty).path_length(start, goal) == pytest.approx(15.0)
    wall = gymnasium.make("octree/WallNear-v0").unwrapped
    assert wall.collides(start, goal)
    around = VoxelPlanner(wall).path_length(start, goal)
    assert 15.0 < around < 30.0
    occ = occupancy_grid(wall.tree, wall.depth, wall.bounds)
    centre = np.floor((np.zeros(3) - occ.lower) / occ.voxel).astype(int)
    assert occ.grid[tuple(centre)] > 0.5  # the wall is in the plot's occupancy
