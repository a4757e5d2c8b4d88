"""Voxel traversal of a segment at one depth of an octree (Amanatides & Woo's 3D DDA).

Both query backends walk segments with these functions, so "which voxels does a move
touch" has one implementation; the backends differ only in how they read a voxel.

A voxel holds the points of its half-open key range (a point on a face belongs to the voxel
on its + side, as OctoMap's keys have it). Where the segment goes from one voxel to the
next through an edge or a corner rather than a face, it touches every voxel around that
edge or corner, not only the one the DDA's tie-break would pick; and the walk always runs
from the same end. So the cells a segment touches do not depend on its direction, and a
move through the edge or corner of an occupied voxel collides.

Coordinates become keys exactly as OctoMap's ``coordToKeyChecked`` does:
``floor(coord * (1 / resolution)) + max_val`` at the finest depth, then shifted right by
``tree_depth - depth`` for a coarser depth.
"""

from __future__ import annotations

import numba
import numpy as np

# numba is a well-kept JIT compiler for numeric Python; cache=True keeps the machine code
# on disk so that only the first import on a machine pays for compilation.
jit = numba.njit(cache=True, nogil=True)
# Small helpers called per voxel are inlined: a real call passes every array as a dozen
# scalars, which costs more than the helper's work.
jit_inline = numba.njit(cache=True, nogil=True, inline="always")
# The per-step kernels allocate nothing (their callers pass every array) and run without
# numba's runtime: with it, each inlined helper that takes arrays increfs and decrefs them,
# atomics numba does not prune across the helper's branches, which made one voxel read
# cost ~50 ns instead of ~2 ns.
jit_noalloc = numba.njit(cache=True, nogil=True, _nrt=False)  # type: ignore[call-overload]  # _nrt: numba's own flag


@jit_inline
def coord_to_key(coord: float, inv_res: float, max_val: int) -> int:
    """OctoMap's key of one coordinate at the finest depth, or -1 outside the key range."""
    scaled = np.floor(coord * inv_res)
    if scaled < -max_val or scaled >= max_val:
        return -1
    return int(scaled) + max_val


# Two crossings closer than this (in voxel edges, along the segment) are one: the segment
# passes through the edge or corner they share. Voxel centres plus or minus a voxel edge
# miss the boundaries by ~1e-12 of a voxel in floating point; a segment in general
# position comes this close to an edge once in ~1e9 crossings.
TIE = 1e-9


@jit_inline
def dda_start(start: np.ndarray, end: np.ndarray, inv_res: float, max_val: int, shift: int, state: np.ndarray) -> int:
    """Set up the walk of the segment between ``start`` and ``end`` in voxels of edge ``2**shift`` keys.

    ``state`` is a (5, 3) float64 scratch array: current cell, end cell, step, next
    crossing parameter and crossing interval per axis. The walk always runs from the
    lexicographically smaller end, so that a segment visits the same cells whichever way
    round it is given, to the last bit of floating point. Returns 1 + the number of voxel
    boundaries the walk crosses (the L1 distance between the end cells), or 0 if an end
    lies outside the key range.
    """
    flip = False
    for axis in range(3):
        if start[axis] != end[axis]:
            flip = end[axis] < start[axis]
            break
    count = 1
    scale = 1.0 / (1 << shift)
    for axis in range(3):
        a, b = (end[axis], start[axis]) if flip else (start[axis], end[axis])
        k0 = coord_to_key(a, inv_res, max_val)
        k1 = coord_to_key(b, inv_res, max_val)
        if k0 < 0 or k1 < 0:
            return 0
        c0, c1 = k0 >> shift, k1 >> shift
        # Continuous position in cell units; floor of it is c0/c1 but for rounding.
        g0 = (a * inv_res + max_val) * scale
        g1 = (b * inv_res + max_val) * scale
        state[0, axis], state[1, axis] = c0, c1
        if c1 != c0:
            state[2, axis] = 1.0 if c1 > c0 else -1.0
            if g1 != g0:
                t = ((c0 + 1 if c1 > c0 else c0) - g0) / (g1 - g0)
                # Rounding can put g0 a hair past the boundary.
                state[3, axis] = min(max(t, 0.0), 1.0)
                state[4, axis] = 1.0 / abs(g1 - g0)
            else:  # ends a hair either side of a boundary, the same after rounding: cross it at once
                state[3, axis] = 0.0
                state[4, axis] = np.inf
        else:
            state[2, axis] = 0.0
            state[3, axis] = np.inf
            state[4, axis] = np.inf
        count += abs(c1 - c0)
    return count


@jit_inline
def dda_next(state: np.ndarray) -> int:
    """Cross the nearest boundary, and with it every other one the segment meets at the same point.

    Returns a bit mask of the axes crossed (0 once the end cell is reached): one bit for a
    face, two for an edge, three for a corner. ``state[0]`` is then the cell beyond; the
    other cells around an edge or corner are ``dda_cell``'s.
    """
    best, best_t = -1, np.inf
    for axis in range(3):
        if state[0, axis] != state[1, axis] and (best < 0 or state[3, axis] < best_t):
            best, best_t = axis, state[3, axis]
    if best < 0:
        return 0
    mask, dt = 0, state[4, best]
    for axis in range(3):
        # Crossings within TIE voxels of each other (along the segment) meet at one edge or corner.
        if state[0, axis] != state[1, axis] and state[3, axis] - best_t <= TIE * (state[4, axis] + dt):
            mask |= 1 << axis
            state[0, axis] += state[2, axis]
            state[3, axis] += state[4, axis]
    return mask


@jit_inline
def dda_cell(state: np.ndarray, mask: int, crossed: int, axis: int) -> int:
    """Key on ``axis`` of the cell around the edge or corner just crossed (``mask`` from ``dda_next``)
    that lies beyond the boundaries of the axes in ``crossed`` (a non-empty subset of ``mask``) only."""
    cell = state[0, axis]
    if (mask >> axis) & 1 and not (crossed >> axis) & 1:
        cell -= state[2, axis]
    return int(cell)


@jit
def segment_cells(start: np.ndarray, end: np.ndarray, inv_res: float, max_val: int, shift: int) -> np.ndarray:
    """Every cell (keys at the coarser depth, (n, 3) int64) that the segment touches, from its lexicographically
    smaller end; where it passes through an edge or corner, every cell around it."""
    state = np.empty((5, 3))
    count = dda_start(start, end, inv_res, max_val, shift, state)
    # Crossing k boundaries at once visits 2**k - 1 <= 3 * k new cells.
    cells = np.empty((max(3 * count - 2, 0), 3), dtype=np.int64)
    n, mask = 0, 1 if count else 0  # the first cell: as one just entered through a face
    while mask:
        for crossed in range(1, 8):
            if crossed & mask == crossed:
                for axis in range(3):
                    cells[n, axis] = dda_cell(state, mask, crossed, axis)
                n += 1
        mask = dda_next(state)
    return cells[:n]


@jit
def segments_cells(
    starts: np.ndarray, ends: np.ndarray, inv_res: float, max_val: int, shift: int
) -> tuple[np.ndarray, np.ndarray]:
    """``segment_cells`` of segments i = 0..n-1 in one call: their cells one after another, and
    how many each has (0: an end outside the key range)."""
    state = np.empty((5, 3))
    bound = 0
    for i in range(starts.shape[0]):
        bound += max(3 * dda_start(starts[i], ends[i], inv_res, max_val, shift, state) - 2, 0)
    cells = np.empty((bound, 3), dtype=np.int64)
    counts = np.zeros(starts.shape[0], dtype=np.int64)
    n = 0
    for i in range(starts.shape[0]):
        these = segment_cells(starts[i], ends[i], inv_res, max_val, shift)
        cells[n : n + these.shape[0]] = these
        counts[i] = these.shape[0]
        n += these.shape[0]
    return cells[:n], counts


def ray_cell_bound(length: float, voxel_size: float) -> int:
    """How many cells ``ray_cells`` may list for a ray of ``length`` through voxels of ``voxel_size``."""
    return 3 * (int(np.ceil(length / voxel_size)) + 1) + 1


@jit_inline
def ray_cells(origin: np.ndarray, vector: np.ndarray, inv_res: float, max_val: int, shift: int, out: np.ndarray) -> int:
    """The cells (keys at the coarser depth) that the ray from ``origin`` to ``origin + vector``
    enters, in order from ``origin``'s, each with the fraction t of ``vector`` at which it enters:
    ``out[k] = (kx, ky, kz, t)`` (``out``: (m, 4) float64, m at least ``ray_cell_bound``).

    Unlike ``dda_start``, the walk runs from the origin, so that the first cell that stops
    the ray is the nearest one; where it meets an edge or a corner it crosses one face at a
    time (x, then y, then z), entering one of the cells around it at the same t. A cell
    outside the key range is listed (with a key of -1 or past the range: no node is there)
    and ends the list. Returns how many cells were listed, 0 if the origin lies outside the
    key range.
    """
    scale = 1.0 / (1 << shift)
    end = (2 * max_val) >> shift  # the first cell past the key range, per axis
    for axis in range(3):
        key = coord_to_key(origin[axis], inv_res, max_val)
        if key < 0:
            return 0
        cell = key >> shift
        out[0, axis] = cell
        g = (origin[axis] * inv_res + max_val) * scale  # position in cell units
        dg = vector[axis] * inv_res * scale
        # Per axis in out's last row, reused as work space: the t of the next face, then its spacing.
        if dg > 0.0:
            out[1, axis], out[2, axis] = max((cell + 1 - g) / dg, 0.0), 1.0 / dg
        elif dg < 0.0:
            out[1, axis], out[2, axis] = max((cell - g) / dg, 0.0), -1.0 / dg
        else:
            out[1, axis], out[2, axis] = np.inf, np.inf
    out[0, 3] = 0.0
    # The walk's state lives in scalars: out's rows 1 and 2 are overwritten as cells are listed.
    cx, cy, cz = out[0, 0], out[0, 1], out[0, 2]
    tx, ty, tz = out[1, 0], out[1, 1], out[1, 2]
    dx, dy, dz = out[2, 0], out[2, 1], out[2, 2]
    sx = 1.0 if vector[0] > 0.0 else -1.0
    sy = 1.0 if vector[1] > 0.0 else -1.0
    sz = 1.0 if vector[2] > 0.0 else -1.0
    count = 1
    while True:
        if tx <= ty and tx <= tz:
            t, cx, tx, cell = tx, cx + sx, tx + dx, cx + sx
        elif ty <= tz:
            t, cy, ty, cell = ty, cy + sy, ty + dy, cy + sy
        else:
            t, cz, tz, cell = tz, cz + sz, tz + dz, cz + sz
        if t >= 1.0:
            return count
        out[count, 0], out[count, 1], out[count, 2], out[count, 3] = cx, cy, cz, t
        count += 1
        if cell < 0 or cell >= end:
            return count


@jit_inline
def box_exit(origin: np.ndarray, vector: np.ndarray, bounds: np.ndarray) -> float:
    """The fraction t in [0, 1] of ``vector`` at which the ray from ``origin`` leaves the box
    ``bounds`` ((2, 3) min/max; 1 if it stays inside, 0 if ``origin`` is outside)."""
    t = 1.0
    for axis in range(3):
        if not bounds[0, axis] <= origin[axis] <= bounds[1, axis]:
            return 0.0
        if vector[axis] > 0.0:
            t = min(t, (bounds[1, axis] - origin[axis]) / vector[axis])
        elif vector[axis] < 0.0:
            t = min(t, (bounds[0, axis] - origin[axis]) / vector[axis])
    return t


@jit
def rays_cells(
    origins: np.ndarray, vectors: np.ndarray, inv_res: float, max_val: int, shift: int, bound: int
) -> tuple[np.ndarray, np.ndarray]:
    """``ray_cells`` of every ray (origin i, vector j) in one call: their (kx, ky, kz, t) rows one
    after another ((k, 4) float64), and how many each has ((n, m) int64)."""
    n, m = origins.shape[0], vectors.shape[0]
    rows = np.empty((n * m * bound, 4))
    counts = np.zeros((n, m), dtype=np.int64)
    at = 0
    for i in range(n):
        for j in range(m):
            counts[i, j] = ray_cells(origins[i], vectors[j], inv_res, max_val, shift, rows[at:])
            at += counts[i, j]
    return rows[:at], counts


@jit
def rays_exit(origins: np.ndarray, vectors: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """``box_exit`` of every ray (origin i, vector j): (n, m) float64."""
    out = np.empty((origins.shape[0], vectors.shape[0]))
    for i in range(origins.shape[0]):
        for j in range(vectors.shape[0]):
            out[i, j] = box_exit(origins[i], vectors[j], bounds)
    return out
