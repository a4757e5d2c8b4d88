"""'auto' start and goal: drawn from the largest face-connected free component, labelled from
the tree's own free nodes (envs/freespace.py), on small OctoMap trees built here; and goals
pulled toward their start (goal_scale, a goal curriculum's lever)."""

import itertools
from collections import deque

import numpy as np
import octomap
import pytest
from scipy import ndimage

import envs
from envs.freespace import free_space
from envs.sampling import FreeSpaceSampler
from envs.world import OctreeWorld

RES = 0.25
ROOM_A = ([0.0, 0.0, 0.0], [4.0, 3.0, 2.0])
ROOM_B = ([5.0, 0.0, 0.0], [8.0, 3.0, 2.0])
WALL = ([4.0, 0.0, 0.0], [5.0, 3.0, 2.0])
DOOR = ([4.0, 1.0, 0.0], [5.0, 1.75, 1.5])
SEALED = ([20.0, 0.0, 0.0], [22.0, 2.0, 2.0])  # free, known, and joined to nothing


def _voxels(boxes, resolution):
    """Centres of the voxels filling each (low, high) box."""
    points = set()
    for low, high in boxes:
        points.update(
            itertools.product(
                *(np.arange(lo + resolution / 2, hi, resolution) for lo, hi in zip(low, high, strict=True))
            )
        )
    return points


def _tree(free=(), occupied=(), resolution=RES):
    """One update per voxel: free ones filling ``free`` (a door cuts its wall), occupied the rest of ``occupied``.

    OctoMap prunes eight equal siblings into their parent as it goes.
    """
    tree = octomap.OcTree(resolution)
    free_points = _voxels(free, resolution)
    for point in sorted(free_points):
        tree.updateNode(np.array(point), False)
    for point in sorted(_voxels(occupied, resolution) - free_points):
        tree.updateNode(np.array(point), True)
    return tree


TWO_ROOMS = _tree(free=[ROOM_A, ROOM_B, DOOR, SEALED], occupied=[WALL])


def _inside(point, box):
    return bool((np.asarray(box[0]) <= point).all() and (point <= np.asarray(box[1])).all())


def _free_cells(world):
    """Query-depth voxels (integer triples) that OctoMap's own search calls free and that lie in the bounds."""
    size = world.voxel_size
    first, last = np.floor(world.bounds / size).astype(int)
    free = set()
    for cell in itertools.product(*(range(a, b + 1) for a, b in zip(first, last, strict=True))):
        centre = (np.array(cell) + 0.5) * size
        node = world.tree.search(centre, world.depth)
        try:
            if world.inside(centre[None])[0] and not world.tree.isNodeOccupied(node):
                free.add(cell)
        except octomap.NullPointerException:
            pass
    return free


def _joined(free, start, goal, size):
    """Breadth-first search over face neighbours in ``free`` from start's voxel to goal's."""
    first, last = (tuple(np.floor(np.asarray(p) / size).astype(int)) for p in (start, goal))
    seen, queue = {first}, deque([first])
    while queue:
        cell = queue.popleft()
        if cell == last:
            return True
        for axis, step in itertools.product(range(3), (-1, 1)):
            nxt = tuple(c + step * (a == axis) for a, c in enumerate(cell))
            if nxt in free and nxt not in seen:
                seen.add(nxt)
                queue.append(nxt)
    return False


@pytest.mark.parametrize("depth", [16, 15])
def test_auto_pairs_are_face_connected_and_min_distance_apart(depth):
    env = envs.OctreeEnv(map=TWO_ROOMS, start_range="auto", goal_range="auto", depth=depth, min_distance=4.0)
    free = _free_cells(env.world)
    crossed = 0
    for seed in range(30):
        env.reset(seed=seed)
        start, goal = env.position, env.goal
        assert np.linalg.norm(start - goal) >= 4.0
        assert env.is_free(np.stack([start, goal])).all()
        assert _joined(free, start, goal, env.voxel_size)
        assert not _inside(start, SEALED) and not _inside(goal, SEALED)
        crossed += _inside(start, ROOM_A) != _inside(goal, ROOM_A)
    assert crossed > 0  # pairs do go through the door


@pytest.mark.parametrize("quick_tries", [envs.sampling.QUICK_GOAL_TRIES, 0])
def test_min_distance_near_the_extent_still_holds(monkeypatch, quick_tries):
    """Few pairs are 8 m apart in the 8 m x 3 m x 2 m rooms: the narrowed goal draw finds them."""
    monkeypatch.setattr(envs.sampling, "QUICK_GOAL_TRIES", quick_tries)  # 0: always the narrowed draw
    world = OctreeWorld(TWO_ROOMS, None, 0, "compiled")
    sampler = FreeSpaceSampler(world, min_distance=8.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        start, goal = sampler.sample(rng)
        assert np.linalg.norm(start - goal) >= 8.0 and world.is_free(np.stack([start, goal])).all()


def test_same_seed_same_pairs():
    world = OctreeWorld(TWO_ROOMS, None, 0, "octomap")
    sampler = FreeSpaceSampler(world, min_distance=3.0)
    draws = [[np.concatenate(sampler.sample(np.random.default_rng(seed))) for seed in (1, 1, 2)] for _ in range(2)]
    np.testing.assert_array_equal(draws[0], draws[1])
    np.testing.assert_array_equal(draws[0][0], draws[0][1])
    assert not np.array_equal(draws[0][0], draws[0][2])
    # Both backends read the same tree, so they share the labelling and give the same pairs.
    other = FreeSpaceSampler(OctreeWorld(TWO_ROOMS, None, 0, "compiled"), min_distance=3.0)
    np.testing.assert_array_equal(np.concatenate(other.sample(np.random.default_rng(1))), draws[0][0])


@pytest.mark.parametrize("bigger", ["first", "second"])
def test_two_disconnected_regions_sample_the_larger(bigger):
    small, large = ([0, 0, 0], [1, 1, 1]), ([3, 0, 0], [5, 2, 1])
    tree = _tree(free=[small, large] if bigger == "second" else [large, small])
    world = OctreeWorld(tree, None, 0, "compiled")
    assert free_space(tree, 16).labels.max() == 1  # two components
    sampler = FreeSpaceSampler(world)
    rng = np.random.default_rng(0)
    points = np.array([p for _ in range(300) for p in sampler.sample(rng)])
    assert all(_inside(p, large) for p in points)
    # Every voxel is equally likely, whatever the node it belongs to.
    assert (points[:, 0] < 4).mean() == pytest.approx(0.5, abs=0.1)


def test_voxels_are_equally_likely_across_pruned_and_fine_nodes():
    """A 2 m cube (one pruned node of 512 voxels) beside a 0.25 m thick slab of single voxels."""
    tree = _tree(free=[([0, 0, 0], [2, 2, 2]), ([2, 0, 0], [2.25, 2, 2])])
    space = free_space(tree, 16)
    assert len(space.lo) < 100 and space.volumes.sum() == 512 + 64  # the cube is few nodes
    sampler = FreeSpaceSampler(OctreeWorld(tree, None, 0, "compiled"))
    rng = np.random.default_rng(3)
    starts = np.array([sampler.sample(rng)[0] for _ in range(4000)])
    share = (starts[:, 0] > 2).mean()
    assert share == pytest.approx(64 / 576, abs=4 * np.sqrt(64 / 576 / 4000))


@pytest.mark.parametrize("spec, depth", [("geb079.bt", 14), ("geb079.bt", 13), (None, 16), (None, 15)])
def test_components_match_a_dense_labelling(spec, depth):
    """The node labelling partitions the free voxels exactly as scipy's face-connected labelling of a dense grid."""
    tree = TWO_ROOMS if spec is None else envs.resolve_map(spec)
    world = OctreeWorld(tree, depth, 0, "compiled")
    centres = world.cell_centres(world.bounds[0], world.bounds[1])
    shape = tuple(len(np.unique(centres[:, a])) for a in range(3))
    dense, count = ndimage.label(world.is_free(centres).reshape(shape))
    by_centre = dict(zip(map(tuple, np.round(centres, 6)), dense.reshape(-1), strict=True))
    ours, labels = envs.sampling.free_components(world)
    theirs = np.array([by_centre[tuple(c)] for c in np.round(ours, 6)])
    assert len(ours) == (dense > 0).sum() and (theirs > 0).all()
    pairs = set(zip(labels, theirs, strict=True))
    assert len(pairs) == len(set(labels)) == count  # one to one


def test_mostly_unknown_bounding_box_works_at_native_depth():
    """Two blocks 300 m apart: 1200 x 1200 x 8 voxels in the box, almost all unknown."""
    near, far = ([0, 0, 0], [2, 1, 1]), ([300, 300, 1], [301, 301, 2])
    tree = _tree(free=[near, far])
    env = envs.OctreeEnv(map=tree, start_range="auto", goal_range="auto", min_distance=1.0)
    for seed in range(5):
        env.reset(seed=seed)
        assert _inside(env.position, near) and _inside(env.goal, near)
    with pytest.raises(ValueError, match="depth") as info:  # listing every voxel is still refused, with advice
        env.world.cell_centres(env.bounds[0], env.bounds[1])
    assert "\n" not in str(info.value)
    # An explicit range is checked against the free nodes, whatever its volume.
    envs.OctreeEnv(map=tree, start_range=[[0.1, 0.1, 0.1], [1.9, 0.9, 0.9]], goal_range=[300.5, 300.5, 1.5])


def test_a_pulled_goal_lies_on_the_segment_in_free_space_nearest_its_scale():
    """Across the two rooms the segment from a start in A to a goal in B, 5 m long, crosses
    the wall (x in [4, 5)) beside the door: a scale that falls in the wall gives the nearest
    free point of the segment (points a voxel apart: the last before the wall at a fraction
    of 0.35, the first after it at 0.6)."""
    start, goal = np.array([2.125, 2.375, 1.875]), np.array([7.125, 2.375, 1.875])  # voxel centres, y beside the door
    env = envs.OctreeEnv(map=TWO_ROOMS, start_range=start, goal_range=goal)
    for scale, expected_x in [(1.0, 7.125), (0.25, 3.375), (0.4, 3.875), (0.45, 3.875), (0.5, 5.125), (0.6, 5.125)]:
        env.task.goal_scale = scale
        env.reset(seed=0)
        np.testing.assert_allclose(env.goal, [expected_x, 2.375, 1.875], atol=1e-9)
        assert env.is_free(env.goal[None])[0]


def test_goal_scale_keeps_the_draws_and_is_checked():
    """Pulling the goal draws nothing: a seed gives the same start at every scale, and the
    same goal at scale 1 as an env without it; a scale outside (0, 1] is refused."""
    kwargs = {"map": TWO_ROOMS, "start_range": "auto", "goal_range": "auto", "min_distance": 4.0}
    plain, near = envs.OctreeEnv(**kwargs), envs.OctreeEnv(**kwargs, goal_scale=0.5)
    for seed in range(5):
        plain.reset(seed=seed)
        near.reset(seed=seed)
        np.testing.assert_array_equal(plain.position, near.position)
        assert np.linalg.norm(near.goal - near.position) < np.linalg.norm(plain.goal - plain.position)
        assert near.is_free(near.goal[None])[0]
        near.task.goal_scale = 1.0
        near.reset(seed=seed)
        np.testing.assert_array_equal(near.goal, plain.goal)
        near.task.goal_scale = 0.5
    for bad in (0, 1.5, -0.1, True, "0.5"):
        with pytest.raises(ValueError, match="goal_scale must be a number in \\(0, 1\\]"):
            near.task.goal_scale = bad


@pytest.mark.parametrize(
    "make, name",
    [
        (
            lambda: envs.OctreeEnv(map=TWO_ROOMS, start_range="auto", goal_range="auto", min_distance=20.0),
            "min_distance",
        ),
        (lambda: envs.OctreeEnv(map=_tree(occupied=[WALL]), start_range="auto", goal_range="auto"), "start_range"),
        (
            lambda: envs.OctreeEnv(map=TWO_ROOMS, start_range=[[0.1, 0.1, 0.1], [4.5, 1, 1]], goal_range=[6, 1, 1]),
            "start_range",
        ),
        (lambda: envs.make_room(0.005, [20, 10, 10]), "resolution"),
        (lambda: envs.make_room(0.001, [2, 2, 2], origin=[40, 0, 0]), "resolution"),
    ],
)
def test_errors_are_one_line_and_name_the_setting(make, name):
    with pytest.raises(ValueError, match=name) as info:
        make()
    assert "\n" not in str(info.value)
