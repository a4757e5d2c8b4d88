"""The planner reference (analysis/planner.py): the first, Python A* (one ``collides`` call per
edge, kept in tests/test_planner.py as the slow reference) against the compiled one, side by
side in one process, on geb079 at depth 16 (0.08 m voxels, 487 x 187 x 39 cells, about
950,000 free: as many cells as a 27 x 32 x 11 m building scan at 0.2 m).

Run ``python -m benchmarks.planner``. Start/goal pairs are the episodes' own (``reset`` of
``octree/Map-v0``, "auto" ranges, seeds 0, 1, ...). It writes ``reports/bench/planner.json``:
the new planner's graph build (seconds, once per map) and ms per query over ``--queries``
pairs; the old one's ms per query over the first ``--old-queries`` of them (a fresh instance
per query, as its answers depend on the queries before it; its voxel grid is not timed);
and that both give the same lengths on those.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the octree ids)
from analysis.planner import VoxelPlanner, warm_up_planner
from tests.test_planner import SlowVoxelPlanner

TARGET_MS = 50.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--queries", type=int, default=100)
    parser.add_argument("--old-queries", type=int, default=3)
    parser.add_argument("--out", default=os.path.join("reports", "bench", "planner.json"))
    args = parser.parse_args()

    env = gym.make("octree/Map-v0", depth=16)
    world = env.unwrapped
    pairs = []
    for seed in range(args.queries):
        env.reset(seed=seed)
        pairs.append((world.position, world.goal))
    warm_up_planner()

    start = time.perf_counter()
    planner = VoxelPlanner(world)
    build_s = time.perf_counter() - start
    new_ms, new_lengths = [], []
    for a, b in pairs:
        start = time.perf_counter()
        new_lengths.append(planner.path_length(a, b))
        new_ms.append(1e3 * (time.perf_counter() - start))

    old_ms, old_lengths = [], []
    for a, b in pairs[: args.old_queries]:
        old = SlowVoxelPlanner(world)
        start = time.perf_counter()
        old_lengths.append(old.path_length(a, b))
        old_ms.append(1e3 * (time.perf_counter() - start))
        print(f"old query {len(old_ms)}: {old_ms[-1]:.0f} ms", flush=True)

    n_old = len(old_lengths)
    report = {
        "map": "geb079.bt at depth 16 (octree/Map-v0)",
        "voxel_size": world.voxel_size,
        "grid_shape": list(planner.shape),
        "free_cells": int(planner.free.sum()),
        "machine": platform.processor() or platform.machine(),
        "new": {
            "build_s": build_s,
            "queries": len(new_ms),
            "ms_per_query_mean": float(np.mean(new_ms)),
            "ms_per_query_median": float(np.median(new_ms)),
            "ms_per_query_max": float(np.max(new_ms)),
            "ms_per_query_with_build": float(np.mean(new_ms) + 1e3 * build_s / len(new_ms)),
            "solvable": int(np.isfinite(new_lengths).sum()),
        },
        "old": {"queries": n_old, "ms_per_query_mean": float(np.mean(old_ms)) if old_ms else None},
        "same_lengths": bool(np.allclose(new_lengths[:n_old], old_lengths, rtol=1e-9)),
        "new_on_the_old_queries_ms_mean": float(np.mean(new_ms[:n_old])) if n_old else None,
        "target_ms_per_query": TARGET_MS,
    }
    report["meets_target"] = report["new"]["ms_per_query_mean"] <= TARGET_MS
    print(json.dumps(report, indent=2))
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
