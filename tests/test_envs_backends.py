"""The compiled backend answers exactly what OctoMap's search(point, depth) returns."""

import numpy as np
import octomap
import pytest

import envs
from envs.query import make_backend
from envs.world import OctreeWorld

ROOM = {
    "type": "room",
    "resolution": 1.0,
    "size": [20.0, 10.0, 10.0],
    "origin": [0.0, 0.0, 0.0],
    "wall_range": [[-1.0, -4.0, -4.0], [1.0, 4.0, 4.0]],
}
SMALL_ROOM = {"type": "room", "resolution": 1.0, "size": [5.0, 5.0, 5.0], "origin": [0.0, 0.0, 0.0]}


def _reference(tree, points, depth):
    """Straight from OctoMap: (log-odds, probability) of search(point, depth), NaN for none."""
    logodds, prob = np.full(len(points), np.nan), np.full(len(points), np.nan)
    for i, p in enumerate(points):
        node = tree.search(p, depth)
        try:
            logodds[i], prob[i] = node.getLogOdds(), node.getOccupancy()
        except octomap.NullPointerException:
            pass
    return logodds, prob


def _probe_points(tree, rng, n):
    """Random points in and around the map, near leaves of every size, and far outside."""
    low, high = np.array(tree.getMetricMin()), np.array(tree.getMetricMax())
    span = high - low
    leaves = [(it.getCoordinate(), it.getSize()) for it in tree.begin_leafs()]
    picks = rng.choice(len(leaves), size=n, replace=len(leaves) < n)
    near = np.array([leaves[i][0] + rng.uniform(-0.75, 0.75, 3) * leaves[i][1] for i in picks])
    # The largest (pruned) leaves, so that coarse ancestors are exercised too.
    sizes = np.array([s for _, s in leaves])
    big = [leaves[i] for i in np.argsort(sizes)[-50:]]
    pruned = np.array([c + rng.uniform(-0.5, 0.5, 3) * s for c, s in big for _ in range(4)])
    around = rng.uniform(low - 0.3 * span, high + 0.3 * span, (n, 3))
    far = np.array(
        [[1e6, 0, 0], [0, -1e6, 0], [0, 0, 3000.0], [-2700.0, 5, 5], [np.float64(32768 * tree.getResolution()), 0, 0]]
    )
    return np.concatenate([near, pruned, around, far])


@pytest.mark.parametrize(
    "spec, depths, n",
    [(SMALL_ROOM, [16, 15], 2000), (ROOM, [16, 15, 14, 13], 3000), ("geb079.bt", [16, 14, 13, 12, 11, 10], 3000)],
)
def test_logodds_match_octomap_at_every_depth(spec, depths, n):
    tree = envs.resolve_map(spec)
    rng = np.random.default_rng(1)
    points = _probe_points(tree, rng, n)
    compiled = make_backend("compiled", tree, depths)
    octo = make_backend("octomap", tree, depths)
    for depth in depths:
        want, _ = _reference(tree, points, depth)
        for backend in (compiled, octo):
            got = backend.logodds(points, depth).astype(np.float64)
            assert np.array_equal(got, want, equal_nan=True), f"depth {depth}"
        assert np.isnan(want).any() and (~np.isnan(want)).any()  # both cases really occur


def test_pruned_ancestor_is_returned_at_finer_depth():
    tree = envs.resolve_map("geb079.bt")
    compiled = make_backend("compiled", tree, [16])
    depth, centre, value = min((it.getDepth(), tuple(it.getCoordinate()), it.getValue()) for it in tree.begin_leafs())
    assert depth < 16
    assert compiled.logodds(np.array([centre]), 16)[0] == np.float32(value)


@pytest.mark.parametrize("spec, depth, visual_range", [(ROOM, 16, 3), ("geb079.bt", 14, 5)])
def test_observations_and_collisions_match(spec, depth, visual_range):
    tree = envs.resolve_map(spec)
    worlds = [OctreeWorld(tree, depth, visual_range, b) for b in ("compiled", "octomap")]
    rng = np.random.default_rng(2)
    low, high = worlds[0].bounds
    positions = rng.uniform(low, high, (300, 3))
    ends = positions + rng.uniform(-3, 3, (300, 3))
    for kind in ("continuous", "discrete"):
        a, b = (w.observe(positions, kind) for w in worlds)
        assert np.array_equal(a, b)
    a, b = (w.collides(positions, ends) for w in worlds)
    assert np.array_equal(a, b) and a.any() and not a.all()
    # The octomap backend's continuous value is the node's own getOccupancy().
    _, prob = _reference(tree, positions + worlds[0].offsets[0], depth)
    assert np.array_equal(
        worlds[0].observe(positions, "continuous")[:, 0], np.where(np.isnan(prob), 1.0, prob).astype(np.float32)
    )


def _marched_fractions(world, origins, vectors, samples):
    """Brute force: per ray, the first of ``samples`` evenly spaced fractions whose point
    OctoMap's own search finds occupied or unknown, or outside the map's bounds (1 if none)."""
    t = np.linspace(0.0, 1.0, samples)
    points = origins[:, None, None] + t[None, None, :, None] * vectors[None, :, None]
    logodds, _ = _reference(world.tree, points.reshape(-1, 3), world.depth)
    blocked = ~(logodds < world.occupancy_threshold_log) | ~world.inside(points.reshape(-1, 3))
    blocked = blocked.reshape(points.shape[:3])
    first = np.where(blocked.any(axis=2), blocked.argmax(axis=2), samples)
    return np.append(t, 1.0)[first], t[1]


@pytest.mark.parametrize("spec, depth", [(ROOM, 16), ("geb079.bt", 14)])
def test_raycast_distances_match_a_brute_force_march(spec, depth):
    """Each ray stops where a march of OctoMap's search along it meets the first occupied or
    unknown voxel or the map's edge, to within the march's spacing; both backends agree exactly."""
    from envs.navigation import RAY_DIRECTIONS

    tree = envs.resolve_map(spec)
    worlds = [OctreeWorld(tree, depth, 1, b) for b in ("compiled", "octomap")]
    rng = np.random.default_rng(6)
    low, high = worlds[0].bounds
    candidates = rng.uniform(low, high, (400, 3))
    origins = candidates[worlds[0].is_free(candidates)][:30]
    vectors = RAY_DIRECTIONS * 6.0 * worlds[0].voxel_size
    got = worlds[1].ray_fractions(origins, vectors)
    np.testing.assert_array_equal(worlds[0].ray_fractions(origins, vectors), got)
    marched, spacing = _marched_fractions(worlds[1], origins, vectors, 600)
    # The ray enters the blocking voxel at got, so the march's first blocked sample lies within one spacing after it.
    assert np.all((got <= marched + 1e-9) & (marched <= got + spacing + 1e-9))
    assert (got == 1.0).any() and (got < 1.0).any() and len(origins) == 30  # free rays and stopped ones both occur


def test_compiled_memory_is_bounded_on_geb079():
    tree = envs.resolve_map("geb079.bt")
    backend = make_backend("compiled", tree, [16])
    # A dense float32 grid over the bounding box would take 4 bytes per finest voxel.
    dense = np.prod((np.array(tree.getMetricMax()) - np.array(tree.getMetricMin())) / tree.getResolution()) * 4
    assert backend.nbytes < dense


@pytest.mark.parametrize(
    "task_id, goal_frame, collision, observation_type, step_levels",
    [
        ("octree/WallNear-v0", "thesis", "stay", "continuous", 0),
        ("octree/RandomDirectionDenseDiscrete-v0", "relative", "stay", "discrete", 0),
        ("octree/Office-v0", "absolute", "stay", "continuous", 0),
        ("octree/WallNear-v0", "relative", "advance", "raycast", 0),
        ("octree/Office-v0", "absolute", "slide", "raycast", 0),
        ("octree/OfficeRandomized-v0", "start", "slide", "raycast", 0),
        ("octree/Office-v0", "start", "stay", "continuous", 2),
        ("octree/OfficeRandomized-v0", "relative", "slide", "raycast", 3),
    ],
)
def test_fused_compiled_step_equals_octomap_step(task_id, goal_frame, collision, observation_type, step_levels):
    """The compiled backend's one-kernel step gives exactly the octomap backend's results."""
    import gymnasium as gym

    runs = []
    for backend in ("compiled", "octomap"):
        # Blocked moves that go on (advance, slide) need episodes that collisions do not end.
        kwargs = dict(
            end_on_collision=collision == "stay",
            collision=collision,
            observation_type=observation_type,
            step_levels=step_levels,
        )
        env = gym.make(task_id, backend=backend, goal_frame=goal_frame, **kwargs)
        rng = np.random.default_rng(4)
        obs, _ = env.reset(seed=9)
        trace = [obs]
        for _ in range(60):
            obs, reward, terminated, truncated, info = env.step(rng.uniform(-1.2, 1.2, 3).astype(np.float32))
            trace.append((obs, reward, terminated, truncated, info, env.unwrapped.position, env.unwrapped.step_size))
            if terminated or truncated:
                trace.append(env.reset()[0])
        runs.append(trace)
    sizes = {step[-1] / env.unwrapped.max_step_size for step in runs[0] if isinstance(step, tuple)}
    assert max(sizes) > 1 if step_levels else sizes == {1.0}  # the scale-invariant steps did grow
    for a, b in zip(*runs, strict=True):
        for x, y in zip(a if isinstance(a, tuple) else (a,), b if isinstance(b, tuple) else (b,), strict=True):
            if isinstance(x, dict):
                assert x.keys() == y.keys()
                for key in x:
                    np.testing.assert_array_equal(x[key], y[key])
            else:
                np.testing.assert_array_equal(x, y)


def test_single_env_returns_new_arrays_every_step():
    env = envs.OctreeEnv(map=ROOM, start_range=[-7.5, 0, 0], goal_range=[7.5, 0, 0])
    first, _ = env.reset(seed=0)
    kept = {key: value.copy() for key, value in first.items()}
    second, *_ = env.step(np.array([0.5, 0.0, 0.0]))
    for key in first:
        assert first[key] is not second[key]
        np.testing.assert_array_equal(first[key], kept[key])  # the step did not write into old arrays


def _scattered_patches_tree():
    """A mostly-unknown map: three small scanned rooms (1.6 m, 0.1 m voxels) kilometres apart."""
    tree = octomap.OcTree(0.1)
    rng = np.random.default_rng(3)
    cells = np.stack(np.meshgrid(*[np.arange(16)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    for corner in ([-1500.0, -1500.0, -20.0], [1400.0, 1300.0, 30.0], [10.0, -700.0, 0.0]):
        for cell in cells:
            # Free inside, an occupied wall on one side and a few scattered obstacles.
            tree.updateNode(np.asarray(corner) + (cell + 0.5) * 0.1, bool(cell[0] == 15 or rng.random() < 0.02))
    return tree


@pytest.mark.parametrize("depth", [16, 14])
def test_compiled_is_exact_and_smaller_than_the_tree_on_a_mostly_unknown_map(depth):
    tree = _scattered_patches_tree()
    # Its bounding box holds ~4e11 voxels: a dense top grid would not fit in memory.
    assert np.prod((np.array(tree.getMetricMax()) - np.array(tree.getMetricMin())) / 0.1) > 1e11
    compiled = make_backend("compiled", tree, [depth])
    points = _probe_points(tree, np.random.default_rng(5), 2000)
    want, _ = _reference(tree, points, depth)
    assert np.array_equal(compiled.logodds(points, depth).astype(np.float64), want, equal_nan=True)
    assert np.isnan(want).any() and (~np.isnan(want)).any()
    assert compiled.nbytes < tree.memoryUsage()


@pytest.mark.parametrize("backend", ["compiled", "octomap"])
def test_scale_levels_count_the_free_depths_above_the_query_depth(backend):
    """Scale-invariant stepping's level at a point: how many of the nodes search(point, d - k),
    k = 1, 2, ..., are free in a row, straight from OctoMap."""
    tree = envs.resolve_map({"type": "building", "seed": 3})
    world = OctreeWorld(tree, None, 1, backend, step_levels=3)
    points = _probe_points(tree, np.random.default_rng(0), 300)
    threshold = tree.getOccupancyThresLog()
    expected = []
    for point in points:
        level = 0
        for k in range(1, 4):
            logodds = _reference(tree, point[None], world.depth - k)[0][0]
            if not logodds < threshold:  # occupied, or no node (NaN)
                break
            level += 1
        expected.append(level)
    np.testing.assert_array_equal(world.scale_levels(points), expected)
    assert set(expected) == {0, 1, 2, 3}  # every level occurs
