"""A simulated lidar sweep: the scan a sensor standing in a map would return, as a user's
scan file, for training and fine-tuning on a map the way it reaches a user.

From each sensor origin, ``rays`` rays on a Fibonacci sphere go out up to ``max_range``
metres through the map at its finest depth (the compiled backend's ray walk); a ray returns
the point where it enters an occupied voxel, a little inside it so that the rebuilt tree
marks that voxel. A ray that meets unknown space first, leaves the map, or reaches its range
returns nothing, as a real sensor's no-return. Written as one PCD file per origin with the
origin as its VIEWPOINT, the scans read back as ``{"clouds": [...]}``: OctoMap then casts
every point from its sensor, as it does for a real scan, so free space is only what the rays
crossed.

    python -m envs.lidar '{"type": "building", "seed": 2000}' --origins 4 --out outputs/scans/b2000
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import octomap

from envs.maps import MapSpec, resolve_map
from envs.world import OctreeWorld

# How far past a ray's entry into the voxel it hit its point lies, in voxel edges.
INSIDE = 0.25


def sphere_directions(n: int) -> np.ndarray:
    """(n, 3) unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"rays must be a whole number >= 1, got {n!r}")
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    ring = np.sqrt(1.0 - z * z)
    angle = np.pi * (3.0 - np.sqrt(5.0)) * k
    return np.stack([ring * np.cos(angle), ring * np.sin(angle), z], axis=1)


def scan(world: OctreeWorld, origin: np.ndarray, rays: int = 20_000, max_range: float = 30.0) -> np.ndarray:
    """(k, 3) float64: the points the rays from ``origin`` return (see the module docstring)."""
    origin = np.asarray(origin, dtype=np.float64).reshape(3)
    if not world.is_free(origin[None])[0]:
        raise ValueError(f"lidar origin {origin.tolist()} is not in free, known space of the map")
    if not np.isfinite(max_range) or max_range <= 0:
        raise ValueError(f"max_range must be a positive number of metres, got {max_range!r}")
    vectors = sphere_directions(rays) * max_range
    t = world.ray_fractions(origin[None], vectors)[0]
    ends = origin + (t + INSIDE * world.voxel_size / max_range)[:, None] * vectors
    hit = (t < 1.0) & world.inside(ends)
    hit[hit] = world.backend.logodds(ends[hit], world.depth) >= world.occupancy_threshold_log
    return ends[hit]


def free_origins(world: OctreeWorld, n: int, seed: int, clearance: float = 0.5) -> np.ndarray:
    """(n, 3) sensor origins drawn uniformly from the map's free space, each with
    ``clearance`` metres of free space along every axis (a sensor is not in a wall)."""
    rng = np.random.default_rng(seed)
    low, high = world.bounds
    found: list[np.ndarray] = []
    for _ in range(1000):
        points = rng.uniform(low, high, (1024, 3))
        ok = world.is_free(points)
        for axis in range(3):
            for sign in (-1.0, 1.0):
                ok &= world.is_free(points + sign * clearance * np.eye(3)[axis])
        found.extend(points[ok])
        if len(found) >= n:
            return np.array(found[:n])
    raise ValueError(f"the map has too little free space for {n} lidar origins with {clearance} m around each")


def write_scan(path: Path, points: np.ndarray, origin: np.ndarray) -> None:
    """One scan as a PCD file whose VIEWPOINT is the sensor's origin (envs.pointcloud reads it back)."""
    from pypcd4 import PointCloud

    cloud = PointCloud.from_xyz_points(points.astype(np.float32))
    x, y, z = (float(v) for v in origin)
    cloud.metadata.viewpoint = (x, y, z, 1.0, 0.0, 0.0, 0.0)  # translation, then a unit quaternion
    cloud.save(path)


def sweep(
    tree: octomap.OcTree, origins: np.ndarray, out: Path, rays: int = 20_000, max_range: float = 30.0
) -> list[Path]:
    """Scan ``tree`` from each of ``origins`` and write ``out/scan_<i>.pcd``; returns the files."""
    world = OctreeWorld(tree, None, 0, "compiled")
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for i, origin in enumerate(np.atleast_2d(origins)):
        path = out / f"scan_{i}.pcd"
        write_scan(path, scan(world, origin, rays, max_range), origin)
        files.append(path)
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m envs.lidar",
        description="Scan a map with a simulated lidar; write one PCD file per sensor origin.",
    )
    example = '{"type": "building", "seed": 2000}'
    parser.add_argument("map", help=f"a map description as JSON ('{example}') or a .bt/.ot path")
    parser.add_argument("--out", required=True, type=Path, help="folder for scan_<i>.pcd")
    parser.add_argument("--origins", type=int, default=4, help="sensor origins, drawn in free space (default 4)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the origins' draw (default 0)")
    parser.add_argument("--rays", type=int, default=20_000, help="rays per origin (default 20000)")
    parser.add_argument("--max-range", type=float, default=30.0, help="metres (default 30)")
    args = parser.parse_args(argv)
    try:
        spec: MapSpec = json.loads(args.map) if args.map.lstrip().startswith("{") else args.map
        tree = resolve_map(spec)
        world = OctreeWorld(tree, None, 0, "compiled")
        files = sweep(tree, free_origins(world, args.origins, args.seed), args.out, args.rays, args.max_range)
    except (ValueError, json.JSONDecodeError) as error:
        print(f"envs.lidar: error: {error}", file=sys.stderr)
        return 2
    clouds = ",".join(os.fspath(f) for f in files)
    override = f"'task.kwargs.map={{clouds:[{clouds}],resolution:{tree.getResolution():g}}}'"
    print(f"wrote {len(files)} scans; train on them with: task=map {override}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
