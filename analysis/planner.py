"""A classical reference the thesis recommended and never ran: A* over free known voxels.

The graph: the centres of the voxels at the env's query depth that ``is_free`` calls free
and known, 26-connected, an edge kept only when the env's own segment test
``collides(a, b)`` says the straight move is clear (so the planner and the agent obey one
collision model). The start and the goal are joined to the free centres of the 3x3x3
voxel block around them (and to each other when the direct segment is clear).

The planner's path ends at the goal; an episode succeeds within ``distance_threshold`` of
it, so the reference length is l = max(L - distance_threshold, 0): where a path whose
last straight segment is at least that long first enters the goal ball (an upper bound
otherwise). SPL (Anderson et al. 2018) = mean over episodes of S * l / max(p, l), with S
the agent's success and p the length of the path the agent moved (collided steps do not
move it). The planner's success rate (a path exists) bounds what any agent can solve.
"""

from __future__ import annotations

import functools
import itertools
import json
from pathlib import Path
from typing import Callable, Protocol

import numpy as np
import pandas as pd

from analysis.env import eval_env_spec, make_eval_env
from analysis.octree_plot import voxel_grid

_NEIGHBOURS = np.array([d for d in itertools.product((-1, 0, 1), repeat=3) if d != (0, 0, 0)])


class NavigableMap(Protocol):
    """What the planner needs of a map: ``env.unwrapped`` of the envs package provides it."""

    bounds: np.ndarray
    voxel_size: float

    def is_free(self, points: np.ndarray) -> np.ndarray: ...

    def collides(self, start: np.ndarray, end: np.ndarray) -> bool: ...


class VoxelPlanner:
    """A* on one map, compiled. The graph is built once per map (so 100 episodes on a
    randomized task cost one graph): every edge between two free cells is tested up front,
    in batches (the env's batched ``world.collides`` where it has one), each move kept as
    one bit of a per-cell mask; connected components of the clear edges answer an
    unreachable goal without a search. The search itself is a numba kernel over the mask."""

    def __init__(self, world: NavigableMap):
        self.world = world
        self.voxel = float(world.voxel_size)
        self.lower, self.shape = voxel_grid(world.bounds, self.voxel)
        axes = [self.lower[i] + self.voxel * (np.arange(n) + 0.5) for i, n in enumerate(self.shape)]
        self.centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
        self.free = np.asarray(world.is_free(self.centres.reshape(-1, 3)), dtype=bool).reshape(self.shape)
        self.mask = self._edge_mask()
        self.labels = _kernels()["labels"](self.mask, _flat_steps(self.shape))
        # The search's buffers (g and h per cell), left all inf and NaN after each query.
        self._dist, self._h = np.full(self.free.size, np.inf), np.full(self.free.size, np.nan)

    def _collides_many(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        batched = getattr(getattr(self.world, "world", None), "collides", None)  # envs' OctreeWorld
        if batched is not None:
            return np.asarray(batched(starts, ends), dtype=bool)
        return np.array([self.world.collides(a, b) for a, b in zip(starts, ends, strict=True)], dtype=bool)

    def _edge_mask(self) -> np.ndarray:
        """uint32 per cell (flat, C order): bit k set when the move to neighbour ``_NEIGHBOURS[k]`` is clear.

        Each edge is tested both ways: the env's segment test need not be symmetric (on geb079
        at depth 14, a move and its reverse disagree on about one edge in eight), and the search
        moves from the cell it expands, as the first planner (which tested lazily) did."""
        mask = np.zeros(self.free.size, dtype=np.uint32)
        flat_centres, flat_ids = self.centres.reshape(-1, 3), np.arange(self.free.size).reshape(self.shape)
        steps = _flat_steps(self.shape)
        for k, step in enumerate(_NEIGHBOURS):
            src = tuple(slice(max(0, -s), n - max(0, s)) for s, n in zip(step, self.shape, strict=True))
            dst = tuple(slice(max(0, s), n - max(0, -s)) for s, n in zip(step, self.shape, strict=True))
            a = flat_ids[src][self.free[src] & self.free[dst]]
            for lo in range(0, len(a), _EDGE_BATCH):
                ca = a[lo : lo + _EDGE_BATCH]
                clear = ~self._collides_many(flat_centres[ca], flat_centres[ca + steps[k]])
                mask[ca[clear]] |= np.uint32(1 << k)
        return mask

    def _cells_around(self, point: np.ndarray) -> np.ndarray:
        """Free cells of the 3x3x3 block around the voxel containing point, (m, 3)."""
        cell = np.floor((point - self.lower) / self.voxel).astype(int)
        cells = cell + np.vstack([np.zeros(3, int), _NEIGHBOURS])
        cells = cells[((cells >= 0) & (cells < self.shape)).all(axis=1)]
        return cells[self.free[tuple(cells.T)]]

    def path_length(self, start: np.ndarray, goal: np.ndarray) -> float:
        """Length of the shortest collision-free path start -> goal in the graph (inf if none)."""
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        if not self.world.collides(start, goal):
            return float(np.linalg.norm(goal - start))  # a straight line cannot be beaten
        # Cells from which the goal is one clear straight move away, and that move's length.
        exits = self._cells_around(goal)
        exits = exits[~self._collides_many(self.centres[tuple(exits.T)], np.broadcast_to(goal, exits.shape))]
        sources = self._cells_around(start)
        sources = sources[~self._collides_many(np.broadcast_to(start, sources.shape), self.centres[tuple(sources.T)])]
        if not len(exits) or not len(sources):
            return np.inf
        exit_ids = np.ravel_multi_index(tuple(exits.T), self.shape)
        source_ids = np.ravel_multi_index(tuple(sources.T), self.shape)
        if not np.isin(self.labels[source_ids], self.labels[exit_ids]).any():
            return np.inf  # no clear edges join them: nothing to search
        return float(
            _kernels()["search"](
                self.mask,
                np.asarray(self.shape, dtype=np.int64),
                self.voxel,
                source_ids,
                np.linalg.norm(self.centres[tuple(sources.T)] - start, axis=1),
                exit_ids,
                np.linalg.norm(goal - self.centres[tuple(exits.T)], axis=1),
                _flat_steps(self.shape),
                self.voxel * np.sqrt((_NEIGHBOURS != 0).sum(axis=1)),
                self._dist,
                self._h,
            )
        )


_SQRT2, _SQRT3 = float(np.sqrt(2.0)), float(np.sqrt(3.0))
_EDGE_BATCH = 1 << 20  # segment tests per batch: 48 MB of end points


def warm_up_planner() -> None:
    """One query on a small room, so that numba's compilation of the kernels is not timed as
    a map's graph build or first query (the benchmarks' timings)."""
    import gymnasium as gym

    import envs  # noqa: F401  (registers the octree ids)

    room = gym.make("octree/WallNear-v0").unwrapped
    room.reset(seed=0)
    VoxelPlanner(room).path_length(room.position, room.goal)


PlannerLookup = Callable[[Path], tuple["VoxelPlanner", float]]


def planner_lookup() -> PlannerLookup:
    """A function from an evaluation's folder (its evaluation.json) to the planner of that
    env's map and the env's distance threshold, one planner per distinct env: a map's graph
    is built once however many runs and tables ask for it. Raises AnalysisError where the
    env cannot be made again."""
    cache: dict[str, tuple[VoxelPlanner, float]] = {}

    def lookup(directory: Path) -> tuple[VoxelPlanner, float]:
        key = json.dumps(eval_env_spec(directory), sort_keys=True)
        if key not in cache:
            world = make_eval_env(directory).unwrapped
            cache[key] = (VoxelPlanner(world), float(world.distance_threshold))
        return cache[key]

    return lookup


def _flat_steps(shape: tuple[int, ...]) -> np.ndarray:
    """The flat-index offset of each of ``_NEIGHBOURS`` in a C-ordered grid of ``shape``."""
    return (_NEIGHBOURS * np.array([shape[1] * shape[2], shape[2], 1])).sum(axis=1).astype(np.int64)


def _search(mask, shape, voxel, sources, source_g, exits, exit_len, steps, step_len, dist, dist_h):
    """A* over the clear edges of ``mask`` from the sources (initial costs source_g) to any of the
    exits (plus exit_len). The heuristic is consistent, so the answer is the exact shortest path
    (the first planner's, which used the straight distance to the goal, a looser bound that
    searched far more cells). A binary heap ordered by f, the deeper entry first on a tie, stale
    entries skipped; ``dist`` is all inf and ``dist_h`` (each node's h) all NaN on entry, and
    both are left so."""
    cand_n = np.empty(max(26, len(sources)), np.int64)
    cand_g = np.empty(max(26, len(sources)))
    cand_n[: len(sources)] = sources
    cand_g[: len(sources)] = source_g
    n_cand = len(sources)
    ny, nz, nyz = shape[1], shape[2], shape[1] * shape[2]
    exit_i, exit_j, exit_k = exits // nyz, (exits // nz) % ny, exits % nz
    heap_f, heap_g, heap_n = np.empty(4096), np.empty(4096), np.empty(4096, np.int64)
    touched = np.empty(4096, np.int64)
    size, n_touched, best = 0, 0, np.inf
    while True:
        for c in range(n_cand):
            node, g = cand_n[c], cand_g[c]
            if not g < dist[node]:
                continue
            if dist[node] == np.inf:
                if n_touched == len(touched):
                    grown = np.empty(2 * len(touched), np.int64)
                    grown[:n_touched] = touched
                    touched = grown
                touched[n_touched] = node
                n_touched += 1
            dist[node] = g
            # h: the fewest grid moves to an exit (the 26-connected grid's own metric, which
            # every path of moves is at least) plus that exit's last straight move; a node
            # reached again by a shorter path keeps the h of its first visit.
            h = dist_h[node]
            if h != h:  # NaN: not computed in this query
                i, j, k = node // nyz, (node // nz) % ny, node % nz
                h = np.inf
                for e in range(len(exits)):
                    d1, d2, d3 = abs(i - exit_i[e]), abs(j - exit_j[e]), abs(k - exit_k[e])
                    lo, hi = min(d1, d2, d3), max(d1, d2, d3)
                    mid = d1 + d2 + d3 - lo - hi
                    h = min(h, voxel * (_SQRT3 * lo + _SQRT2 * (mid - lo) + (hi - mid)) + exit_len[e])
                dist_h[node] = h
            f = g + h
            if size == len(heap_f):
                grown_f, grown_g, grown_n = np.empty(2 * size), np.empty(2 * size), np.empty(2 * size, np.int64)
                grown_f[:size], grown_g[:size], grown_n[:size] = heap_f, heap_g, heap_n
                heap_f, heap_g, heap_n = grown_f, grown_g, grown_n
            pos = size
            size += 1
            while pos > 0:
                up = (pos - 1) // 2
                if heap_f[up] < f or (heap_f[up] == f and heap_g[up] >= g):
                    break
                heap_f[pos], heap_g[pos], heap_n[pos] = heap_f[up], heap_g[up], heap_n[up]
                pos = up
            heap_f[pos], heap_g[pos], heap_n[pos] = f, g, node
        n_cand = 0
        found = False
        while size > 0:
            f, g, node = heap_f[0], heap_g[0], heap_n[0]
            size -= 1
            last_f, last_g, last_n = heap_f[size], heap_g[size], heap_n[size]
            pos = 0
            while True:
                child = 2 * pos + 1
                if child >= size:
                    break
                if child + 1 < size and (
                    heap_f[child + 1] < heap_f[child]
                    or (heap_f[child + 1] == heap_f[child] and heap_g[child + 1] > heap_g[child])
                ):
                    child += 1
                if heap_f[child] < last_f or (heap_f[child] == last_f and heap_g[child] > last_g):
                    heap_f[pos], heap_g[pos], heap_n[pos] = heap_f[child], heap_g[child], heap_n[child]
                    pos = child
                else:
                    break
            heap_f[pos], heap_g[pos], heap_n[pos] = last_f, last_g, last_n
            if f >= best:
                size = 0  # the heuristic is admissible: nothing left can improve on best
                break
            if g > dist[node]:
                continue  # a stale entry
            found = True
            break
        if not found:
            break
        for e in range(len(exits)):
            if exits[e] == node and g + exit_len[e] < best:
                best = g + exit_len[e]
        bits = np.int64(mask[node])
        for k in range(len(steps)):
            if (bits >> k) & 1:
                cand_n[n_cand] = node + steps[k]
                cand_g[n_cand] = g + step_len[k]
                n_cand += 1
    for t in range(n_touched):
        dist[touched[t]] = np.inf
        dist_h[touched[t]] = np.nan
    return best


def _labels(mask, steps):
    """Connected components of the cells joined by a clear move either way (union-find): a
    label per cell, flat. Cells with different labels cannot reach each other."""
    parent = np.arange(mask.size)
    for a in range(mask.size):
        bits = np.int64(mask[a])
        if bits == 0:
            continue
        for k in range(len(steps)):
            if (bits >> k) & 1:
                ra, rb = a, a + steps[k]
                while parent[ra] != ra:
                    parent[ra] = parent[parent[ra]]
                    ra = parent[ra]
                while parent[rb] != rb:
                    parent[rb] = parent[parent[rb]]
                    rb = parent[rb]
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
    for a in range(mask.size):
        r = a
        while parent[r] != r:
            r = parent[r]
        parent[a] = r
    return parent


@functools.cache
def _kernels() -> dict:
    """The compiled kernels, made on first use. envs, where importable, is imported first: it
    sets numba's cache directory, which numba reads once, on its own first import."""
    try:
        import envs  # noqa: F401
    except ImportError:
        pass
    import numba

    jit = numba.njit(cache=True, nogil=True)
    return {"search": jit(_search), "labels": jit(_labels)}


def episode_summary(episodes: pd.DataFrame) -> pd.DataFrame:
    """Per run and episode: start, goal, success S and the agent's path length p."""
    ep = episodes.sort_values(["run", "episode", "t"])
    moved = np.linalg.norm(ep[["ax", "ay", "az"]].to_numpy(float), axis=1) * ~ep["collision"].to_numpy(bool)
    ep = ep.assign(moved=moved)
    grouped = ep.groupby(["run", "episode"], sort=True)
    first = grouped.first()
    return pd.DataFrame(
        {
            "start": list(first[["x", "y", "z"]].to_numpy(float)),
            "goal": list(first[["goal_x", "goal_y", "goal_z"]].to_numpy(float)),
            # The last step's: an episode that reached the goal and left it (fixed_horizon) failed.
            "success": grouped["success"].last(),
            "agent_length": grouped["moved"].sum(),
        }
    ).reset_index()


def spl_terms(summary: pd.DataFrame, planner_length: np.ndarray, distance_threshold: float) -> pd.DataFrame:
    """summary with the reference length l and each episode's S * l / max(p, l)."""
    ref = np.maximum(np.asarray(planner_length, float) - distance_threshold, 0.0)
    p = summary["agent_length"].to_numpy(float)
    s = summary["success"].to_numpy(bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        # l = 0 (start already inside the ball) makes the ratio 0/0; success alone counts then.
        term = np.where(ref > 0, s * ref / np.maximum(p, ref), s.astype(float))
    solvable = np.isfinite(ref)
    return summary.assign(
        planner_length=planner_length, reference_length=ref, solvable=solvable, spl_term=np.where(solvable, term, 0.0)
    )


def spl_table(terms: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """Per task and variant: episodes, agent success, SPL, planner success (upper bound)."""
    frame = terms.merge(runs[["run", "task", "variant"]], on="run")
    grouped = frame.groupby(["task", "variant"], sort=True)
    return pd.DataFrame(
        {
            "episodes": grouped.size(),
            "success": grouped["success"].mean(),
            "spl": grouped["spl_term"].mean(),
            "planner_success": grouped["solvable"].mean(),
            "median_reference_length": grouped["reference_length"].median(),
            "median_agent_length": grouped["agent_length"].median(),
        }
    ).reset_index()
