"""The segment test gives the same answer both ways round, on both backends, and is
conservative where a segment passes exactly through a voxel edge or corner (issue 25).

``python -m benchmarks.envs --symmetry`` runs the same checks on 1,000,000 segments a map.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np
import octomap
import pytest

from benchmarks.envs import SYMMETRY_MAPS, neighbour_moves, neighbour_reference, symmetry_map, symmetry_segments
from envs.raycast import segment_cells
from envs.world import OctreeWorld

BACKENDS = ("compiled", "octomap")


@functools.cache
def _worlds(label: str) -> dict[str, OctreeWorld]:
    tree, depth = symmetry_map(label)
    return {backend: OctreeWorld(tree, depth, 1, backend) for backend in BACKENDS}


def _answers(worlds: dict[str, OctreeWorld], starts: np.ndarray, ends: np.ndarray) -> dict[tuple[str, str], np.ndarray]:
    return {
        (backend, way): world.collides(*pair)
        for backend, world in worlds.items()
        for way, pair in (("forward", (starts, ends)), ("backward", (ends, starts)))
    }


@pytest.mark.parametrize("label", SYMMETRY_MAPS)
def test_both_directions_and_both_backends_agree(label):
    """Random segments, moves from voxel centres to neighbours, and segments between points on
    voxel centres, faces, edges and corners (ending on them, lying in faces, through edges)."""
    worlds = _worlds(label)
    for kind, (starts, ends) in symmetry_segments(worlds["compiled"], np.random.default_rng(11), 3000).items():
        answers = _answers(worlds, starts, ends)
        want = answers["compiled", "forward"]
        for key, got in answers.items():
            assert np.array_equal(got, want), (label, kind, key, int((got != want).sum()))
        if kind != "random":  # random ones mostly leave a scanned map's known space
            assert want.any() and not want.all(), (label, kind)


@pytest.mark.parametrize("label", SYMMETRY_MAPS)
def test_neighbour_moves_collide_iff_a_voxel_around_a_crossing_is_not_free(label):
    """A move of 1 or 2 voxels to one of the 26 neighbours passes exactly through faces, edges
    or corners: it collides iff one of the voxels around them is occupied or unknown."""
    worlds = _worlds(label)
    world = worlds["compiled"]
    starts, directions, hops = neighbour_moves(world, np.random.default_rng(12), 4000)
    ends = starts + directions * hops[:, None] * world.voxel_size
    want = neighbour_reference(world, starts, directions, hops)
    for key, got in _answers(worlds, starts, ends).items():
        assert np.array_equal(got, want), (label, key, int((got != want).sum()))
    diagonal = np.abs(directions).sum(axis=1) > 1
    assert want[diagonal].any() and not want[diagonal].all()


def _block_tree(occupied: tuple[int, int, int]) -> octomap.OcTree:
    """Free known voxels (edge 1 m) over -2..3 per axis, one occupied voxel at ``occupied``."""
    tree = octomap.OcTree(1.0)
    for cell in itertools.product(range(-2, 4), repeat=3):
        tree.updateNode(np.array(cell, dtype=np.float64) + 0.5, cell == occupied)
    tree.updateInnerOccupancy()
    return tree


@pytest.mark.parametrize("occupied", list(itertools.product((0, 1), repeat=3)))
def test_a_segment_through_a_corner_or_edge_of_an_occupied_voxel_collides(occupied):
    """Every voxel around the corner (1, 1, 1), occupied in turn: each diagonal through the
    corner between free voxel centres collides, and each move through one of the corner's edges
    next to the voxel; a move that passes 1e-6 voxel beside the corner touches only the voxels it
    enters. Both ways round, both backends (the old walk missed the voxel on one of them)."""
    worlds = {b: OctreeWorld(_block_tree(occupied), None, 1, b) for b in BACKENDS}
    corner, voxel = np.ones(3), np.array(occupied, dtype=np.float64)
    through, clear = [], []
    for sign in itertools.product((-0.5, 0.5), repeat=3):
        start, end = corner - sign, corner + sign
        if not (np.floor(start) == voxel).all() and not (np.floor(end) == voxel).all():
            through.append((start, end))
        for axis in range(3):  # through the edge along `axis`: the voxel collides if it touches it
            start_e, end_e = start.copy(), end.copy()
            start_e[axis] = end_e[axis] = voxel[axis] + 0.5
            if not (np.floor(start_e) == voxel).all() and not (np.floor(end_e) == voxel).all():
                through.append((start_e, end_e))
        # Shifted by 1e-6 voxel along x, away from the occupied voxel, it passes the corner on
        # the other side of x = 1: it touches the 4 voxels there and its end voxels, no other.
        away = np.array([1e-6 if voxel[0] == 0 else -1e-6, 0, 0])
        shifted = (start + away, end + away)
        if not any((np.floor(p) == voxel).all() for p in shifted):
            clear.append(shifted)
    assert len(through) >= 3 * 4 and len(clear) >= 1
    for (start, end), want in [(pair, True) for pair in through] + [(pair, False) for pair in clear]:
        for world in worlds.values():
            assert world.collides(start, end)[0] == want and world.collides(end, start)[0] == want, (start, end)


def _half_open_cells(start: np.ndarray, end: np.ndarray) -> set[tuple[int, int, int]]:
    """Cells of edge 1 whose box the segment crosses for a stretch (its end cells too): brute force."""
    low, high = np.floor(np.minimum(start, end)), np.floor(np.maximum(start, end))
    d = end - start
    out = {tuple(np.floor(start).astype(int)), tuple(np.floor(end).astype(int))}
    for cell in itertools.product(*(range(int(a), int(b) + 1) for a, b in zip(low, high, strict=True))):
        t0, t1 = 0.0, 1.0
        for axis in range(3):
            if d[axis] == 0:
                if not cell[axis] <= start[axis] < cell[axis] + 1:
                    t0 = 2.0
                continue
            a, b = (cell[axis] - start[axis]) / d[axis], (cell[axis] + 1 - start[axis]) / d[axis]
            t0, t1 = max(t0, min(a, b)), min(t1, max(a, b))
        if t0 < t1:
            out.add(cell)
    return out


def test_walk_visits_the_cells_a_segment_in_general_position_crosses():
    """Away from edges and corners the walk is the plain DDA: every cell the segment crosses, once."""
    rng = np.random.default_rng(13)
    starts = rng.uniform(-20, 20, (400, 3))
    ends = starts + rng.uniform(-4, 4, starts.shape) * rng.choice([0.1, 1.0], (400, 1))
    axis = rng.integers(0, 3, 50)
    ends[np.arange(50), axis] = starts[np.arange(50), axis]  # some parallel to a face
    for start, end in zip(starts, ends, strict=True):
        cells = segment_cells(start, end, 1.0, 32768, 0) - 32768
        assert len({tuple(c) for c in cells}) == len(cells)
        assert {tuple(c) for c in cells} == _half_open_cells(start, end), (start, end)


def test_ends_a_hair_either_side_of_a_boundary():
    """Ends in two voxels that round to one position in key units: both voxels, no division by 0."""
    worlds = _worlds("room of WallNear-v0")
    start, end = np.array([[-4.5, 1e-13, 0.5]]), np.array([[-4.5, -1e-13, 0.5]])
    info = worlds["compiled"].backend.info
    cells = segment_cells(start[0], end[0], info.inv_res, info.max_val, 0)
    assert len(cells) == 2 and set(cells[:, 1] - info.max_val) == {-1, 0}
    for world in worlds.values():
        assert not world.collides(start, end)[0] and not world.collides(end, start)[0]
