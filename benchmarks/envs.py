"""Environment speed: single-env steps/s per backend and batched steps/s per N, every task.

Run ``python -m benchmarks.envs`` (``taskset -c 1 python -m benchmarks.envs`` for "one
core"). Prints a table and writes ``reports/bench/envs.json``: records {task, backend,
num_envs, steps_per_s} (num_envs 0 = the single env from ``gymnasium.make``), the compiled
form's memory for geb079 at depth 16, and the two target ratios. Each measurement runs
for a fixed wall-clock budget, not a step count, so the slow octomap backend takes as
long as the fast one; the budget is split into rounds and the fastest round counts, so
that other processes on the machine disturb the numbers less. Every env steps once
before timing, so that numba's compilation (cached on disk after the first run) is not
timed.

``python -m benchmarks.envs --symmetry`` checks the segment test instead of timing steps:
``--segments`` (1,000,000) segments per map (the tasks' rooms, geb079 at depths 14, 15 and
16, a scanned room built from a point cloud), a third each random, moves of one or two
voxels from free voxel centres to one of the 26 neighbours, and segments between points on
voxel centres, faces, edges and corners; each asked both ways round on both backends. It
prints and writes ``reports/bench/envs_symmetry.json`` (per map and kind: segments, answers
that differ between directions and between backends, neighbour moves whose answer is not
"any voxel around the crossing is occupied or unknown", seconds).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

import envs
from envs.query import make_backend
from envs.world import DIRECTIONS, OctreeWorld

BATCH_SIZES = (1, 64, 1024, 4096)
# Where observation_type=raycast is timed beside each task's own observation (compiled backend).
RAYCAST_TASKS = ("octree/WallNear-v0", "octree/WallFar-v0", "octree/Office-v0")
RAYCAST_BATCH = 1024
ROUNDS = 3


def _best_rate(run_round: Callable[[float], tuple[int, float]], budget_s: float) -> float:
    """Steps/s of the fastest of ``ROUNDS`` rounds; ``run_round(seconds)`` returns (steps, elapsed)."""
    return max(steps / elapsed for steps, elapsed in (run_round(budget_s / ROUNDS) for _ in range(ROUNDS)))


def _single_steps_per_s(task_id: str, backend: str, budget_s: float, **kwargs: Any) -> float:
    env = gym.make(task_id, backend=backend, **kwargs)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (4096, 3)).astype(np.float32)
    env.step(actions[-1])  # warm-up: the first call may compile a kernel
    env.reset(seed=0)
    steps = 0

    def run_round(seconds: float) -> tuple[int, float]:
        nonlocal steps
        first, start = steps, time.perf_counter()
        while time.perf_counter() - start < seconds or steps - first < 10:
            _, _, terminated, truncated, _ = env.step(actions[steps % len(actions)])
            if terminated or truncated:
                env.reset()
            steps += 1
        return steps - first, time.perf_counter() - start

    return _best_rate(run_round, budget_s)


def _batched_steps_per_s(task_id: str, num_envs: int, budget_s: float, **kwargs: Any) -> float:
    vec = gym.make_vec(task_id, num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    vec.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, (8, num_envs, 3)).astype(np.float32)
    vec.step(actions[0])  # warm-up (first call of each kernel shape)
    steps = 0

    def run_round(seconds: float) -> tuple[int, float]:
        nonlocal steps
        first, start = steps, time.perf_counter()
        while time.perf_counter() - start < seconds or steps - first < 3:
            vec.step(actions[steps % len(actions)])
            steps += 1
        return (steps - first) * num_envs, time.perf_counter() - start

    return _best_rate(run_round, budget_s)


def _building_costs(budget_s: float, seeds: int = 16) -> dict[str, float]:
    """What training on generated buildings pays for its maps: CPU seconds to generate
    ``seeds`` buildings side by side, to make a batched env on them (compiled backend, free
    space), and steps/s of that env with rays and episodes drawn over every building."""
    from envs.generated import _cached_building

    _cached_building.cache_clear()
    spec = {"type": "building", "seed": list(range(seeds))}
    start = time.process_time()
    envs.resolve_map(spec)
    built = time.process_time() - start
    kwargs = dict(map=spec, components="all", min_distance=3.0, observation_type="raycast", goal_frame="relative")
    start = time.process_time()
    gym.make_vec("octree/Map-v0", num_envs=1, vectorization_mode="vector_entry_point", **kwargs).close()
    made = time.process_time() - start
    rate = _batched_steps_per_s("octree/Map-v0", RAYCAST_BATCH, budget_s, **kwargs)
    # Scale-invariant stepping reads up to 2 more depths a step and walks rays up to 4x longer.
    scaled = _batched_steps_per_s("octree/Map-v0", RAYCAST_BATCH, budget_s, **kwargs, step_levels=2)
    return {
        "buildings": seeds,
        "build_cpu_s": built,
        "make_env_cpu_s": made,
        "raycast_steps_per_s": rate,
        "step_levels_2_steps_per_s": scaled,
    }


def scanned_room_tree(resolution: float = 0.1) -> Any:
    """A point-cloud map: the walls of a 4 x 3 x 2.4 m room and a pillar, scanned from one origin
    (free where the rays passed, occupied where they ended, unknown behind the pillar)."""
    step = resolution / 2
    size = np.array([4.0, 3.0, 2.4])
    axes = [np.arange(0, s + step / 2, step) - s / 2 for s in size]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    walls = grid[(np.abs(np.abs(grid) - size / 2) < 1e-9).any(1)]
    # A 0.4 m square pillar from floor to ceiling at (1.0, 0.6), seen from the origin.
    pz = np.arange(-1.2, 1.2, step)
    side = np.arange(-0.2, 0.2 + step / 2, step)
    faces = [np.stack([np.full_like(side, 0.8), 0.6 + side], -1), np.stack([1.0 + side, np.full_like(side, 0.4)], -1)]
    pillar = np.array([[x, y, z] for face in faces for x, y in face for z in pz])
    return envs.tree_from_point_clouds([np.concatenate([walls, pillar])], [[0.05, -0.35, 0.15]], resolution)


ROOM_TASKS = ("RandomDirectionSparseContinuous-v0", "EmptyRandomized-v0", "WallNear-v0")
SYMMETRY_MAPS = (
    *(f"room of {task}" for task in ROOM_TASKS),
    *(f"geb079 depth {depth}" for depth in (14, 15, 16)),
    "scanned room (point cloud, 0.1 m)",
)


def symmetry_map(label: str) -> tuple[Any, int | None]:
    """(tree, query depth) of one of ``SYMMETRY_MAPS``, the maps the symmetry check runs on."""
    if label.startswith("room of "):
        return envs.resolve_map(gym.spec(f"octree/{label[8:]}").kwargs["map"]), None
    if label.startswith("geb079 depth "):
        return envs.resolve_map("geb079.bt"), int(label[13:])
    if label.startswith("scanned room"):
        return scanned_room_tree(), None
    raise ValueError(f"no symmetry map {label!r}")


def voxel_centres(world: OctreeWorld, points: np.ndarray) -> np.ndarray:
    """Centres of the query-depth voxels that hold ``points``."""
    info = world.backend.info
    keys = np.floor(points * info.inv_res).astype(np.int64) + info.max_val
    return info.cell_centres(keys >> (info.tree_depth - world.depth), world.depth)


def free_centres(world: OctreeWorld, rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` centres of free voxels, drawn uniformly from the voxels of the map's box."""
    low, high = world.bounds
    found: list[np.ndarray] = []
    while sum(map(len, found)) < n:
        centres = voxel_centres(world, rng.uniform(low, high, (max(4 * n, 1000), 3)))
        found.append(centres[world.is_free(centres)])
    return np.concatenate(found)[:n]


def neighbour_moves(world: OctreeWorld, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Moves of ``hops`` (1 or 2) voxels from free voxel centres towards one of the 26 neighbours:
    (starts, directions, hops)."""
    starts = free_centres(world, rng, n)
    return starts, DIRECTIONS[rng.integers(0, 26, n)], rng.integers(1, 3, n)


def neighbour_reference(world: OctreeWorld, starts: np.ndarray, directions: np.ndarray, hops: np.ndarray) -> np.ndarray:
    """What such a move must answer: it collides iff a voxel it passes through or touches at the
    faces, edges and corners it crosses (per hop, the 2**k voxels c + s, s_a in {0, d_a}) is
    occupied or unknown, or it leaves the map."""
    out = np.zeros(len(starts), dtype=bool)
    for corner in np.array(list(np.ndindex(2, 2, 2))):
        for hop in range(2):
            cells = starts + (directions * (corner + hop)) * world.voxel_size
            out |= (hop < hops) & ~world.is_free(cells)
    return out


def lattice_segments(world: OctreeWorld, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Segments between points on voxel centres, faces, edges and corners, up to 2 voxels apart:
    they end on boundaries, lie in faces and pass exactly through edges and corners."""
    r = world.voxel_size
    starts = free_centres(world, rng, n) + rng.integers(-1, 2, (n, 3)) * r / 2
    ends = voxel_centres(world, starts + rng.integers(-2, 3, (n, 3)) * r) + rng.integers(-1, 2, (n, 3)) * r / 2
    return starts, ends


def symmetry_segments(world: OctreeWorld, rng: np.random.Generator, n: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """About ``n`` segments of three kinds: random, neighbour (moves from voxel centres), lattice."""
    k = n // 3
    low, high = world.bounds
    starts = rng.uniform(low, high, (n - 2 * k, 3))
    starts_n, directions, hops = neighbour_moves(world, rng, k)
    return {
        "random": (starts, starts + rng.uniform(-3, 3, starts.shape) * world.voxel_size),
        "neighbour": (starts_n, starts_n + directions * hops[:, None] * world.voxel_size),
        "lattice": lattice_segments(world, rng, k),
    }


def _symmetry(segments: int, seed: int) -> list[dict]:
    records = []
    print(f"{'map':44s} {'kind':10s} {'segments':>9s} {'asymmetric':>10s} {'backends':>9s} {'not ref':>8s} {'s':>7s}")
    for label in SYMMETRY_MAPS:
        tree, depth = symmetry_map(label)
        worlds = {b: OctreeWorld(tree, depth, 1, b) for b in ("compiled", "octomap")}
        rng = np.random.default_rng(seed)
        kinds = symmetry_segments(worlds["compiled"], rng, segments)
        for kind, (starts, ends) in kinds.items():
            start = time.perf_counter()
            answers = {}
            for backend, world in worlds.items():
                for way, (a, b) in (("forward", (starts, ends)), ("backward", (ends, starts))):
                    chunks = [world.collides(a[i : i + 100_000], b[i : i + 100_000]) for i in range(0, len(a), 100_000)]
                    answers[backend, way] = np.concatenate(chunks)
            seconds = time.perf_counter() - start
            record = {
                "map": label,
                "depth": worlds["compiled"].depth,
                "kind": kind,
                "segments": len(starts),
                "asymmetric": {b: int((answers[b, "forward"] != answers[b, "backward"]).sum()) for b in worlds},
                "backends_differ": int(
                    sum((answers["compiled", w] != answers["octomap", w]).sum() for w in ("forward", "backward"))
                ),
                "colliding": float(answers["compiled", "forward"].mean()),
                "seconds": seconds,
            }
            if kind == "neighbour":
                world = worlds["compiled"]
                steps = (ends - starts) / world.voxel_size
                hops = np.abs(steps).max(axis=1).round().astype(np.int64)
                want = neighbour_reference(world, starts, np.round(steps / hops[:, None]), hops)
                record["not_reference"] = int((answers["compiled", "forward"] != want).sum())
            records.append(record)
            worst = max(record["asymmetric"].values())
            print(
                f"{label:44s} {kind:10s} {record['segments']:9,d} {worst:10,d} {record['backends_differ']:9,d} "
                f"{record.get('not_reference', ''):>8} {seconds:7.1f}",
                flush=True,
            )
    return records


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=0.4, help="seconds per measurement")
    parser.add_argument("--out", default=None, help="default reports/bench/envs.json (--smoke: reports/bench/smoke/)")
    parser.add_argument("--smoke", action="store_true", help="a tiny budget: checks that it runs, measures nothing")
    parser.add_argument("--symmetry", action="store_true", help="check the segment test both ways round, both backends")
    parser.add_argument("--segments", type=int, default=1_000_000, help="--symmetry: segments per map")
    parser.add_argument("--seed", type=int, default=0, help="--symmetry: the segments' seed")
    args = parser.parse_args()
    if args.symmetry:
        start = time.perf_counter()
        records = _symmetry(args.segments // 1000 if args.smoke else args.segments, args.seed)
        out = args.out or os.path.join("reports", "bench", *(["smoke"] if args.smoke else []), "envs_symmetry.json")
        total = sum(r["segments"] for r in records)
        asymmetric = sum(max(r["asymmetric"].values()) for r in records)
        differ = sum(r["backends_differ"] for r in records)
        wrong = sum(r.get("not_reference", 0) for r in records)
        print(
            f"\n{total:,} segments, {asymmetric:,} asymmetric, {differ:,} backend differences, "
            f"{wrong:,} neighbour moves not as the reference, {time.perf_counter() - start:.0f} s"
        )
        os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
        with open(out + ".tmp", "w") as f:
            json.dump({"records": records, "segments_per_map": args.segments, "seed": args.seed}, f, indent=2)
        os.replace(out + ".tmp", out)
        print(f"wrote {out}")
        if asymmetric or differ or wrong:
            raise SystemExit(1)
        return
    if args.smoke:
        args.budget = 0.01
    args.out = args.out or os.path.join("reports", "bench", *(["smoke"] if args.smoke else []), "envs.json")

    records = []
    print(f"{'task':42s} {'backend':9s} {'num_envs':>8s} {'steps/s':>12s}")
    for task_id in envs.TASK_IDS:
        rows = [(b, 0, _single_steps_per_s(task_id, b, args.budget)) for b in ("octomap", "compiled")]
        rows += [("compiled", n, _batched_steps_per_s(task_id, n, args.budget)) for n in BATCH_SIZES]
        for backend, num_envs, rate in rows:
            records.append({"task": task_id, "backend": backend, "num_envs": num_envs, "steps_per_s": rate})
            print(f"{task_id:42s} {backend:9s} {num_envs if num_envs else 'single':>8} {rate:12,.0f}", flush=True)
    raycast = {}
    for task_id in RAYCAST_TASKS:
        for num_envs in (0, RAYCAST_BATCH):
            rate = (
                _batched_steps_per_s(task_id, num_envs, args.budget, observation_type="raycast")
                if num_envs
                else _single_steps_per_s(task_id, "compiled", args.budget, observation_type="raycast")
            )
            raycast[(task_id, num_envs)] = rate
            print(f"{task_id + ' raycast':42s} {'compiled':9s} {num_envs if num_envs else 'single':>8} {rate:12,.0f}")

    buildings = _building_costs(args.budget)
    print(
        f"{buildings['buildings']} generated buildings: {buildings['build_cpu_s']:.2f} CPU s to build, "
        f"{buildings['make_env_cpu_s']:.2f} to make an env on them, {buildings['raycast_steps_per_s']:,.0f} "
        f"steps/s at N={RAYCAST_BATCH} with rays, {buildings['step_levels_2_steps_per_s']:,.0f} with step_levels=2"
    )

    tree = envs.resolve_map("geb079.bt")
    compiled = make_backend("compiled", tree, [16])
    memory = {
        "map": "geb079.bt",
        "depth": 16,
        "compiled_bytes": compiled.nbytes,
        "octomap_tree_bytes": int(tree.memoryUsage()),
        "dense_grid_bytes_float32": int(
            np.prod(np.ceil((np.array(tree.getMetricMax()) - np.array(tree.getMetricMin())) / tree.getResolution())) * 4
        ),
    }
    rate = {(r["task"], r["backend"], r["num_envs"]): r["steps_per_s"] for r in records}
    ratios = {task: rate[(task, "compiled", 0)] / rate[(task, "octomap", 0)] for task in envs.TASK_IDS}
    summary = {
        "compiled_over_octomap_single": ratios,
        "min_compiled_over_octomap_single": min(ratios.values()),
        "empty_randomized_4096_steps_per_s": rate[("octree/EmptyRandomized-v0", "compiled", 4096)],
        # Steps/s with the 26 rays over steps/s with the task's own voxel observation.
        "raycast_over_voxels": {
            f"{task} {'single' if n == 0 else n}": r / rate[(task, "compiled", n)] for (task, n), r in raycast.items()
        },
    }
    print(
        f"\ncompiled form of geb079.bt at depth 16: {memory['compiled_bytes'] / 2**20:.2f} MiB "
        f"(OctoMap tree {memory['octomap_tree_bytes'] / 2**20:.2f} MiB, dense float32 grid "
        f"{memory['dense_grid_bytes_float32'] / 2**20:.2f} MiB)"
    )
    print(f"compiled / octomap single-env speed: min {summary['min_compiled_over_octomap_single']:.1f}x")
    print(f"EmptyRandomized batched at N=4096: {summary['empty_randomized_4096_steps_per_s']:,.0f} steps/s")
    for key, ratio in summary["raycast_over_voxels"].items():
        print(f"raycast / voxel observation, {key}: {ratio:.2f}x the steps/s")

    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    report = {
        "records": records,
        "memory": memory,
        "buildings": buildings,
        "summary": summary,
        "budget_s": args.budget,
        "machine": {
            "python": platform.python_version(),
            "processor": platform.processor(),
            "cpu_count": os.cpu_count(),
            "cpus_used": len(os.sched_getaffinity(0)),
            "load_average": os.getloadavg(),
        },
    }
    tmp = args.out + ".tmp"
    with open(tmp, "w") as f:
        json.dump(report, f, indent=2)
    os.replace(tmp, args.out)  # only complete files exist
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
