"""Large maps: the "auto" start/goal sampler before and after envs/freespace.py, and the
compiled backend's size, on geb079 and on a synthetic building at 0.05 m.

Run ``python -m benchmarks.maps``. It measures, and writes to ``reports/bench/maps.json``:

* geb079 at depth 16, side by side in one process: the old sampler's labelling (a dense
  grid over the bounding box, labelled by scipy; kept here only as the baseline) against
  the new one (union-find over the tree's free nodes), each the best of ``--rounds``
  after a warm-up, and that both find the same component;
* a 60 x 60 x 11.2 m three-storey building at 0.05 m (walls, floor slabs, doors, a
  stairwell, pillars, unscanned and sealed rooms, unknown outside), written as a ``.bt``
  file and opened by ``gymnasium.make("octree/Map-v0", map=path)`` with "auto" ranges at
  its native depth 16, in a fresh process: seconds and peak memory (ru_maxrss) of that
  call, then each part on its own (reading the file, the compiled backend, the free-space
  labelling) and the compiled form's size against the OctoMap tree's.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

import numpy as np

RESOLUTION = 0.05
HEIGHT = 11.2  # three 3.2 m storeys between four 0.4 m slabs
# The grid the building is painted on: x, y in [-32, 32) m, z in [0, 12.8) m, so that its
# corner sits on a key boundary of 128 voxels and the first levels need no padding.
GRID_LOW = np.array([-32.0, -32.0, 0.0])
GRID_SHAPE = (1280, 1280, 256)
UNKNOWN, FREE, OCCUPIED, SPLIT = 0, 1, 2, 3  # SPLIT: 2-bit code of an inner node in a .bt stream


# --- the old sampler's labelling, the baseline ------------------------------------------


def dense_largest_component(world) -> np.ndarray:
    """What envs.sampling did before: label a dense grid over the bounding box, keep the largest component."""
    from scipy import ndimage

    centres = world.cell_centres(world.bounds[0], world.bounds[1])
    shape = tuple(len(np.unique(centres[:, a])) for a in range(3))
    labels, _ = ndimage.label(world.is_free(centres).reshape(shape))
    labels = labels.reshape(-1)
    return centres[labels == np.argmax(np.bincount(labels)[1:]) + 1]


def _best_seconds(run: Callable[[], object], rounds: int) -> tuple[float, object]:
    """Fastest of ``rounds`` calls (other processes on the machine disturb the others) and the last result."""
    best, result = np.inf, None
    for _ in range(rounds):
        start = time.perf_counter()
        result = run()
        best = min(best, time.perf_counter() - start)
    return best, result


def geb079_side_by_side(rounds: int) -> dict:
    """Old and new labelling of geb079 at depth 16, best of ``rounds`` each, and whether they agree."""
    import envs
    from envs.freespace import FreeSpace, free_space
    from envs.sampling import free_components
    from envs.world import OctreeWorld

    tree = envs.resolve_map("geb079.bt")
    worlds = {depth: OctreeWorld(tree, depth, 0, "compiled") for depth in (14, 16)}  # backends built untimed
    dense_largest_component(worlds[14])  # warm-up: the kernels' first calls load compiled code
    _ = FreeSpace(tree, 14).largest

    old_s, old_cells = _best_seconds(lambda: dense_largest_component(worlds[16]), rounds)
    new_s, _ = _best_seconds(lambda: FreeSpace(tree, 16).largest, rounds)  # a fresh one each round: no cache
    space = free_space(tree, 16)
    centres, labels = free_components(worlds[16])
    new_cells = centres[labels == space.labels[space.largest[0]] + 1]
    same = len(old_cells) == len(new_cells) and np.array_equal(
        old_cells[np.lexsort(old_cells.T)], new_cells[np.lexsort(new_cells.T)]
    )
    return {
        "map": "geb079.bt",
        "depth": 16,
        "bounding_box_voxels": int(len(worlds[16].cell_centres(*worlds[16].bounds))),
        "free_nodes": int(len(space.lo)),
        "free_voxels": int(space.volumes.sum()),
        "largest_component_voxels": int(len(new_cells)),
        "same_component": bool(same),
        "old_dense_s": old_s,
        "new_nodes_s": new_s,
        "speedup": old_s / new_s,
    }


# --- the synthetic building --------------------------------------------------------------


def building_labels() -> np.ndarray:
    """Labels (uint8, GRID_SHAPE, 0.05 m voxels from GRID_LOW) of a three-storey 60 x 60 x 11.2 m building.

    Walls lie on a 0.2 m grid and slabs on 0.4 m, as a building's would roughly; doors,
    pillars and the stairwell sit on 0.05 m, so every depth of the tree has nodes.
    """
    grid = np.zeros(GRID_SHAPE, dtype=np.uint8)

    def paint(low, high, value):
        first = np.round((np.asarray(low, dtype=float) - GRID_LOW) / RESOLUTION).astype(int)
        last = np.round((np.asarray(high, dtype=float) - GRID_LOW) / RESOLUTION).astype(int)
        grid[first[0] : last[0], first[1] : last[1], first[2] : last[2]] = value

    paint((-30, -30, 0), (30, 30, HEIGHT), FREE)  # scanned inside; outside stays unknown
    floors = (0.4, 4.0, 7.6)  # top of each storey's 0.4 m slab; storeys are 3.2 m high
    for top in (*floors, HEIGHT):
        paint((-30, -30, top - 0.4), (30, 30, top), OCCUPIED)
    for side in (-30, 29.6):  # outer walls, 0.4 m
        paint((side, -30, 0), (side + 0.4, 30, HEIGHT), OCCUPIED)
        paint((-30, side, 0), (30, side + 0.4, HEIGHT), OCCUPIED)
    lines = np.arange(-24.0, 25.0, 6.0)  # interior walls every 6 m, 0.2 m thick: 10 x 10 rooms
    for at in lines:
        paint((at, -30, 0), (at + 0.2, 30, HEIGHT), OCCUPIED)
        paint((-30, at, 0), (30, at + 0.2, HEIGHT), OCCUPIED)
    starts = np.concatenate([[-29.6], lines + 0.2])  # each room's inside, per axis: starts[i]..ends[i]
    ends = np.concatenate([lines, [29.6]])

    # Room (i, j) of a storey: 0 not scanned (its inside unknown, its doors open onto that),
    # 7 sealed (free and known, but no door joins it to the rest), anything else plain.
    def kind(i: int, j: int, storey: int) -> int:
        return (3 * i + 5 * j + storey) % 13

    for storey, floor in enumerate(floors):
        for i, j in itertools.product(range(len(starts)), repeat=2):
            x, y = starts[i], starts[j]
            if kind(i, j, storey) == 0:
                paint((x, y, floor), (ends[i], ends[j], floor + 3.2), UNKNOWN)
            shift = 0.05 * ((7 * i + 3 * j + storey) % 10)
            # A 1 m x 2.1 m door through the wall into the next room along x, and one along y.
            if i < len(lines) and 7 not in (kind(i, j, storey), kind(i + 1, j, storey)):
                paint((lines[i], y + 1.5 + shift, floor), (lines[i] + 0.2, y + 2.5 + shift, floor + 2.1), FREE)
            if j < len(lines) and 7 not in (kind(i, j, storey), kind(i, j + 1, storey)):
                paint((x + 2.5 + shift, lines[j], floor), (x + 3.5 + shift, lines[j] + 0.2, floor + 2.1), FREE)
            if kind(i, j, storey) in (2, 9):  # a 0.35 m pillar
                paint((x + 4.05, y + 4.05, floor), (x + 4.4, y + 4.4, floor + 3.2), OCCUPIED)
        if storey:  # the stairwell: an opening in the slab below, in a room scanned on every storey
            paint((starts[1], -29.6, floor - 0.4), (starts[1] + 3.15, -27.55, floor), FREE)
    return grid


def _spread(values: np.ndarray) -> np.ndarray:
    """Bits of each value moved to every third bit (the Morton interleave), uint64."""
    v = values.astype(np.uint64) & np.uint64(0xFFFF)
    for shift, mask in ((16, 0x0000FF0000FF), (8, 0x00F00F00F00F), (4, 0x0C30C30C30C3), (2, 0x249249249249)):
        v = (v | (v << np.uint64(shift))) & np.uint64(mask)
    return v


def write_bt(path: str, labels: np.ndarray, corner_key: np.ndarray, resolution: float, tree_depth: int = 16) -> int:
    """Write the OctoMap ``.bt`` file of the tree whose finest voxels are ``labels``; returns its node count.

    ``labels[i, j, k]`` is the voxel with key ``corner_key + (i, j, k)``; everything else is
    unknown. Eight equal children become one leaf, as OctoMap prunes. The stream is what
    ``OcTree::writeBinary`` writes: per inner node, depth first, two bytes holding a 2-bit
    code per child (0 unknown, 1 free, 2 occupied, 3 inner), children in key-bit order.
    """
    codes, origin = labels, np.asarray(corner_key, dtype=np.int64)
    levels, positions, first_bytes, second_bytes = [], [], [], []
    nodes = 1  # the root
    for level in range(tree_depth - 1, -1, -1):  # the level of the parents made in this pass
        pad_low = origin % 2
        pad_high = (np.array(codes.shape) + pad_low) % 2
        if pad_low.any() or pad_high.any():
            codes = np.pad(codes, list(zip(pad_low, pad_high, strict=True)))
            origin = origin - pad_low
        parents = codes
        for axis in range(3):  # a pair of equal codes stays, any other pair (or SPLIT) becomes SPLIT
            a, b = (parents[(slice(None),) * axis + (slice(half, None, 2),)] for half in (0, 1))
            parents = np.where(a == b, a, np.uint8(SPLIT))
        blocks = codes.reshape(codes.shape[0] // 2, 2, codes.shape[1] // 2, 2, codes.shape[2] // 2, 2)
        inner = np.nonzero(parents == SPLIT)
        # Child i of a node: bit 0 of i is x, bit 1 y, bit 2 z (OctoMap's computeChildIdx).
        children = blocks[inner[0], :, inner[1], :, inner[2], :]  # (n, 2x, 2y, 2z)
        children = children.transpose(0, 3, 2, 1).reshape(-1, 8).astype(np.uint16)
        weights = (1 << (2 * (np.arange(8) % 4))).astype(np.uint16)
        first_bytes.append((children[:, :4] * weights[:4]).sum(axis=1).astype(np.uint8))
        second_bytes.append((children[:, 4:] * weights[4:]).sum(axis=1).astype(np.uint8))
        nodes += int((children != UNKNOWN).sum())
        positions.append(np.stack(inner, axis=-1) + origin // 2)
        levels.append(np.full(len(inner[0]), level))
        codes, origin = parents, origin // 2
    if codes.reshape(-1)[0] != SPLIT:
        raise ValueError("write_bt: the labels are uniform; a .bt file needs an inner root")
    level = np.concatenate(levels)
    position = np.concatenate(positions).astype(np.uint64)
    morton = (
        _spread(position[:, 0]) | (_spread(position[:, 1]) << np.uint64(1)) | (_spread(position[:, 2]) << np.uint64(2))
    ) << (np.uint64(3) * (tree_depth - level).astype(np.uint64))
    order = np.lexsort((level, morton))  # depth first: a node, then its children's subtrees in order
    data = np.stack([np.concatenate(first_bytes)[order], np.concatenate(second_bytes)[order]], axis=1)
    header = (
        f"# Octomap OcTree binary file\n# (feel free to add / change comments, but leave the first line as it "
        f"is!)\n#\nid OcTree\nsize {nodes}\nres {resolution}\ndata\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode())
        f.write(data.tobytes())
    return nodes


def check_bt(tree, labels: np.ndarray, corner_key: np.ndarray, n: int = 20000) -> bool:
    """Does OctoMap's search agree with the labels at n random voxels (and their 0.05 m neighbourhood)?"""
    import octomap

    rng = np.random.default_rng(0)
    cells = rng.integers(0, labels.shape, size=(n, 3))
    info_max = 1 << (tree.getTreeDepth() - 1)
    threshold = tree.getOccupancyThresLog()
    for cell in cells:
        point = (cell + corner_key - info_max + 0.5) * tree.getResolution()
        try:
            state = OCCUPIED if tree.search(point).getLogOdds() >= threshold else FREE
        except octomap.NullPointerException:
            state = UNKNOWN
        if state != labels[tuple(cell)]:
            return False
    return True


def _peak_mib() -> float:
    """This process's peak resident memory. VmHWM, not ru_maxrss: Linux carries ru_maxrss over
    from the parent through fork and exec, so a child would report the parent's peak."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024  # kB
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def measure_sampler_alone(path: str) -> dict:
    """In a fresh process: Map-v0 on the octomap backend, which compiles nothing: the file and the sampler."""
    import gymnasium as gym

    import envs  # noqa: F401 (registers the tasks)

    start = time.perf_counter()
    gym.make("octree/Map-v0", map=path, backend="octomap")
    return {"make_s": time.perf_counter() - start, "make_peak_mib": _peak_mib()}


def measure_map(path: str) -> dict:
    """In a fresh process: Map-v0 with "auto" ranges at native depth, then its parts one by one."""
    import gymnasium as gym

    import envs
    from envs.freespace import FreeSpace
    from envs.query import CompiledLayer, TreeNodes
    from envs.world import OctreeWorld

    out = {"peak_after_imports_mib": _peak_mib()}
    start = time.perf_counter()
    env = gym.make("octree/Map-v0", map=path).unwrapped
    out["make_s"] = time.perf_counter() - start
    out["make_peak_mib"] = _peak_mib()
    start = time.perf_counter()
    pairs = []
    for seed in range(100):
        env.reset(seed=seed)
        pairs.append((env.position, env.goal))
    out["reset_ms"] = (time.perf_counter() - start) * 10
    out["pairs_free"] = bool(all(env.is_free(np.stack(pair)).all() for pair in pairs))
    tree = env.tree
    out["depth"], out["tree_nodes"] = env.depth, int(tree.size())
    out["octomap_tree_mib"] = tree.memoryUsage() / 2**20
    out["compiled_mib"] = env.world.backend.nbytes / 2**20
    out["compiled_grid_depths"] = list(env.world.backend.layers[0].depths)
    # The parts again on fresh objects (gym.make used caches built once).
    start = time.perf_counter()
    envs.maps._cached_file.__wrapped__(os.path.abspath(path), 0.0)
    out["read_file_s"] = time.perf_counter() - start
    start = time.perf_counter()
    nodes = TreeNodes(tree)  # the .ot stream, read by numba
    out["compiled_node_list_s"] = time.perf_counter() - start
    start = time.perf_counter()
    CompiledLayer(nodes, env.depth)
    out["compiled_layer_s"] = time.perf_counter() - start
    del nodes
    start = time.perf_counter()
    space = FreeSpace(tree, env.depth)
    out["free_nodes_s"] = time.perf_counter() - start
    start = time.perf_counter()
    largest = space.largest
    out["free_labels_s"] = time.perf_counter() - start
    out["free_nodes"], out["components"] = int(len(space.lo)), int(space.labels.max() + 1)
    out["free_voxels"], out["largest_component_voxels"] = int(space.volumes.sum()), int(space.volumes[largest].sum())
    world = OctreeWorld(tree, env.depth, 0, "compiled")
    shift = 16 - env.depth
    first, last = (np.floor(world.bounds / tree.getResolution()).astype(np.int64) + (1 << 15)) >> shift
    out["bounding_box_voxels"] = int(np.prod(last - first + 1))
    try:
        dense_largest_component(world)
        out["old_dense"] = "ran"
    except ValueError as error:  # the old sampler's limit, with today's message
        out["old_dense"] = f"refused: {error}"
    out["peak_mib"] = _peak_mib()
    return out


def building(path: str) -> dict:
    """Paint the building, write its .bt, and check the file against the labels."""
    import envs

    start = time.perf_counter()
    labels = building_labels()
    corner_key = np.round(GRID_LOW / RESOLUTION).astype(np.int64) + (1 << 15)
    nodes = write_bt(path, labels, corner_key, RESOLUTION)
    seconds = time.perf_counter() - start
    tree = envs.load_tree(path)
    return {
        "size_m": [60.0, 60.0, HEIGHT],
        "resolution": RESOLUTION,
        "nodes": nodes,
        "build_s": seconds,
        "file_mib": os.path.getsize(path) / 2**20,
        "read_back_nodes": int(tree.size()),
        "labels_agree": check_bt(tree, labels, corner_key),
    }


def _fresh_process(flag: str, path: str) -> dict:
    """Run one measurement in a new interpreter, so that its time and peak memory are its own."""
    child = subprocess.run(
        [sys.executable, "-m", "benchmarks.maps", flag, path], capture_output=True, text=True, check=True
    )
    return json.loads(child.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help="timed rounds per sampler on geb079 (best counts)")
    parser.add_argument("--out", default=os.path.join("reports", "bench", "maps.json"))
    # The fresh processes' parts.
    parser.add_argument("--measure", metavar="PATH", help=argparse.SUPPRESS)
    parser.add_argument("--measure-sampler", metavar="PATH", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.measure or args.measure_sampler:
        print(json.dumps(measure_map(args.measure) if args.measure else measure_sampler_alone(args.measure_sampler)))
        return

    geb = geb079_side_by_side(args.rounds)
    print(
        f"geb079 at depth 16 ({geb['bounding_box_voxels']:,} voxels in the box, {geb['free_nodes']:,} free nodes): "
        f"old dense {geb['old_dense_s']:.3f} s, new {geb['new_nodes_s']:.3f} s, {geb['speedup']:.1f}x, "
        f"same component: {geb['same_component']}",
        flush=True,
    )
    with tempfile.TemporaryDirectory() as scratch:
        path = os.path.join(scratch, "building.bt")
        made = building(path)
        print(
            f"building: {made['nodes']:,} nodes, {made['file_mib']:.1f} MiB .bt in {made['build_s']:.1f} s, "
            f"labels agree: {made['labels_agree']}",
            flush=True,
        )
        run, alone = (_fresh_process(flag, path) for flag in ("--measure", "--measure-sampler"))
    print(
        f"Map-v0 on the building at depth {run['depth']}: {run['make_s']:.2f} s, peak {run['make_peak_mib']:.0f} MiB "
        f"({run['peak_after_imports_mib']:.0f} MiB after imports); reset {run['reset_ms']:.2f} ms"
    )
    print(
        f"  parts: read {run['read_file_s']:.2f} s, compiled node list {run['compiled_node_list_s']:.2f} s + "
        f"layer {run['compiled_layer_s']:.2f} s, free nodes {run['free_nodes_s']:.2f} s + labels "
        f"{run['free_labels_s']:.2f} s"
    )
    print(
        f"  on the octomap backend (the file and the sampler only): {alone['make_s']:.2f} s, peak "
        f"{alone['make_peak_mib']:.0f} MiB"
    )
    print(
        f"  compiled form {run['compiled_mib']:.1f} MiB (grids at depths {run['compiled_grid_depths']}) vs OctoMap "
        f"tree {run['octomap_tree_mib']:.1f} MiB; "
        f"{run['bounding_box_voxels']:,} voxels in the box; old sampler: {run['old_dense']}"
    )
    report = {
        "geb079": geb,
        "building": {**made, **run, "octomap_backend": alone},
        "targets": {
            "building_make_under_10_s": run["make_s"] < 10,
            "building_peak_under_2_gib": run["make_peak_mib"] < 2048,
            "geb079_at_least_5x": geb["speedup"] >= 5,
            "compiled_below_tree": run["compiled_mib"] < run["octomap_tree_mib"],
        },
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "load_average": os.getloadavg(),
        },
    }
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
    os.replace(tmp, args.out)  # only complete files exist
    print(f"targets: {report['targets']}\nwrote {args.out}")


if __name__ == "__main__":
    main()
