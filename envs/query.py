"""The two ways of reading an octree, behind one interface.

``OctomapBackend`` asks OctoMap for every voxel (the reference). ``CompiledBackend``
compiles the tree once per query depth into a few levels of grids that give, for every
point, exactly the node ``tree.search(point, depth)`` returns: the node at that depth,
a pruned ancestor where the tree is coarser, or nothing (unknown, outside the map).

A backend answers in log-odds (float32, NaN = no node); ``envs.world`` turns those into
observations and collision decisions, the same way for both.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Sequence

import numpy as np
import octomap

from envs.options import BackendName, choice
from envs.raycast import (
    coord_to_key,
    dda_cell,
    dda_next,
    dda_start,
    jit,
    jit_inline,
    jit_noalloc,
    ray_cell_bound,
    ray_cells,
    rays_cells,
    segments_cells,
)


class TreeInfo:
    """The constants of a tree that key arithmetic needs."""

    def __init__(self, tree: octomap.OcTree) -> None:
        self.tree = tree
        self.tree_depth = int(tree.getTreeDepth())
        self.resolution = float(tree.getResolution())
        self.inv_res = 1.0 / self.resolution  # as OctoMap's resolution_factor
        self.max_val = 1 << (self.tree_depth - 1)
        self.occ_thres_log = np.float32(tree.getOccupancyThresLog())

    def cell_centres(self, cells: np.ndarray, depth: int) -> np.ndarray:
        """Metric centres of cells given as keys at ``depth``."""
        shift = self.tree_depth - depth
        return ((cells << shift) + (1 << shift) / 2 - self.max_val) * self.resolution


class Backend:
    """Reads log-odds at points and decides whether segments cross non-free voxels."""

    def __init__(self, info: TreeInfo, depths: Sequence[int]) -> None:
        self.info = info
        self.depths = tuple(int(d) for d in depths)

    def logodds(self, points: np.ndarray, depth: int) -> np.ndarray:
        """Log-odds of the node ``search(point, depth)`` returns, NaN for none; (n,) float32."""
        raise NotImplementedError

    def sample(self, positions: np.ndarray, offsets: np.ndarray, layer_of_offset: np.ndarray) -> np.ndarray:
        """(n, m) log-odds at ``positions[:, None] + offsets``, offset j read at ``depths[layer_of_offset[j]]``."""
        raise NotImplementedError

    def blocked(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """(n,) bool: does segment i touch a voxel at ``depths[0]`` that is occupied or unknown."""
        raise NotImplementedError

    def ray_fractions(self, origins: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        """(n, m) float64: the fraction t of ray ``origins[i] + t * vectors[j]`` (t in [0, 1])
        before it enters a voxel at ``depths[0]`` that is occupied or unknown (1: none)."""
        raise NotImplementedError

    def ray_bound(self, vectors: np.ndarray) -> int:
        """Rows of work space that ``ray_cells`` needs for the longest of ``vectors``."""
        voxel = self.info.resolution * 2 ** (self.info.tree_depth - self.depths[0])
        return ray_cell_bound(float(np.linalg.norm(vectors, axis=1).max(initial=0.0)), voxel)

    @property
    def nbytes(self) -> int:
        """Memory the backend holds beyond the tree itself."""
        return 0


class OctomapBackend(Backend):
    """Every query is an OctoMap ``search`` call: slow, and the reference for the other."""

    def logodds(self, points: np.ndarray, depth: int) -> np.ndarray:
        out = np.empty(len(points), dtype=np.float32)
        tree = self.info.tree
        for i, point in enumerate(np.asarray(points, dtype=np.float64)):
            node = tree.search(point, depth)
            try:
                out[i] = node.getLogOdds()
            except octomap.NullPointerException:  # the binding's way of saying NULL
                out[i] = np.nan
        return out

    def sample(self, positions: np.ndarray, offsets: np.ndarray, layer_of_offset: np.ndarray) -> np.ndarray:
        out = np.empty((len(positions), len(offsets)), dtype=np.float32)
        for j, (offset, layer) in enumerate(zip(offsets, layer_of_offset, strict=True)):
            out[:, j] = self.logodds(positions + offset, self.depths[layer])
        return out

    def blocked(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        info, depth = self.info, self.depths[0]
        starts, ends = np.ascontiguousarray(starts, dtype=np.float64), np.ascontiguousarray(ends, dtype=np.float64)
        cells, counts = segments_cells(starts, ends, info.inv_res, info.max_val, info.tree_depth - depth)
        return _any_not_free(self.logodds(info.cell_centres(cells, depth), depth), counts, info.occ_thres_log)

    def ray_fractions(self, origins: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        info, depth = self.info, self.depths[0]
        origins, vectors = np.ascontiguousarray(origins, dtype=np.float64), np.ascontiguousarray(vectors, np.float64)
        rows, counts = rays_cells(
            origins, vectors, info.inv_res, info.max_val, info.tree_depth - depth, self.ray_bound(vectors)
        )
        centres = info.cell_centres(rows[:, :3].astype(np.int64), depth)
        return _first_not_free(self.logodds(centres, depth), rows[:, 3], counts, info.occ_thres_log)


@jit
def _any_not_free(values: np.ndarray, counts: np.ndarray, occ_thres: float) -> np.ndarray:
    """Per segment, whether one of its ``counts[i]`` cells' log-odds (one after another in
    ``values``) is occupied or unknown; a segment without cells has an end outside the keys."""
    out = np.empty(counts.shape[0], dtype=np.bool_)
    first = 0
    for i in range(counts.shape[0]):
        out[i] = counts[i] == 0
        for j in range(first, first + counts[i]):
            out[i] |= not values[j] < occ_thres  # NaN compares False: unknown is not free
        first += counts[i]
    return out


@jit
def _first_not_free(values: np.ndarray, entries: np.ndarray, counts: np.ndarray, occ_thres: float) -> np.ndarray:
    """Per ray, the entry t (``entries``) of the first of its ``counts`` cells whose log-odds
    (one ray after another in ``values``) is occupied or unknown; 1 if none, 0 if it has no cells."""
    out = np.ones(counts.shape)
    first = 0
    for i in range(counts.shape[0]):
        for j in range(counts.shape[1]):
            if counts[i, j] == 0:  # its origin lies outside the keys
                out[i, j] = 0.0
            for k in range(first, first + counts[i, j]):
                if not values[k] < occ_thres:
                    out[i, j] = entries[k]
                    break
            first += counts[i, j]
    return out


# ---------------------------------------------------------------------------------------
# Compiled form: per query depth d, grids at a few depths c_0 < c_1 < ... < c_m = d. The
# top one is dense at depth c_0 over the cells that hold answer nodes; every other one is
# made of blocks, one per inner node at the depth above it, of (2**(c_i - c_{i-1}))**3
# cells. A cell of a coarse grid (the top one and blocks above d, in ``coarse_brick``,
# int32) holds the offset of the block under it (plus ``_BLOCK`` if that is a block of
# coarse cells, not a brick of voxels in ``bricks``), or, negative, ~i for the uniform
# log-odds ``coarse_val[i]`` (0: NaN, no node) of a leaf that covers it; a voxel (a cell
# at d) holds its node's log-odds. So memory follows the tree's size:
# unknown space and pruned leaves cost a cell of the grid they end at, and big ones end
# at a coarse one. The depths are chosen per query depth to save memory, but each grid
# below the top is one more dependent read per query, so one is added only where it
# halves the memory.
# ---------------------------------------------------------------------------------------

MAX_LEVELS = 4  # grids below the top one, at most (a query reads at most this many + 1 cells)

# Columns of the per-layer table handed to the compiled kernels: the top grid's first
# cell and size, where the layer's cells start in the coarse and brick arrays,
# tree_depth - d, and d - c_i for i = 0..m.
_LO, _SHAPE, _COARSE_OFF, _BRICK_OFF, _TSHIFT, _SHIFTS = 0, 3, 6, 7, 8, 9
_TABLE_COLUMNS = _SHIFTS + MAX_LEVELS + 1
# Added to a coarse cell that points at a block of coarse cells: the common read (a top
# cell that is a tile or points at a brick) then needs no look at the layer's levels.
_BLOCK = 1 << 30


@jit_noalloc
def _descend(
    dx: int,
    dy: int,
    dz: int,
    layer: int,
    cell: int,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
) -> float:
    """``_lookup`` below a top cell that points at a block of coarse cells (dx, dy, dz: the voxel's key at d).

    A real call, not inlined: a loop in the inlined path made every read ~8% slower, even
    on layers that never enter it.
    """
    row = np.uint64(layer)
    shift, level = table[row, _SHIFTS], 1
    while cell >= _BLOCK:
        finer = table[row, _SHIFTS + level]
        side = shift - finer  # the block's edge is 2**side cells
        mask = (1 << side) - 1
        local = (((((dx >> finer) & mask) << side) | ((dy >> finer) & mask)) << side) | ((dz >> finer) & mask)
        cell = coarse_brick[np.uint64(table[row, _COARSE_OFF] + cell - _BLOCK + local)]
        if cell < 0:
            return coarse_val[np.uint64(~cell)]
        shift, level = finer, level + 1
    mask = (1 << shift) - 1
    local = ((((dx & mask) << shift) | (dy & mask)) << shift) | (dz & mask)
    return bricks[np.uint64(table[row, _BRICK_OFF] + cell + local)]


@jit_inline
def _lookup(
    kx: int,
    ky: int,
    kz: int,
    layer: int,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
) -> float:
    """Log-odds at finest-depth key (kx, ky, kz) read at one layer's depth (NaN = no node)."""
    # Scalar reads only: slicing a row would create an array view per call. Indices are
    # unsigned, so that numba adds no wraparound for negative ones: that paid for the
    # test of ``_BLOCK`` below.
    row = np.uint64(layer)
    tshift, shift = table[row, _TSHIFT], table[row, _SHIFTS]
    dx, dy, dz = kx >> tshift, ky >> tshift, kz >> tshift
    ix = (dx >> shift) - table[row, _LO]
    iy = (dy >> shift) - table[row, _LO + 1]
    iz = (dz >> shift) - table[row, _LO + 2]
    sy, sz = table[row, _SHAPE + 1], table[row, _SHAPE + 2]
    if ix < 0 or iy < 0 or iz < 0 or ix >= table[row, _SHAPE] or iy >= sy or iz >= sz:
        return np.float32(np.nan)
    cell = coarse_brick[np.uint64(table[row, _COARSE_OFF] + (ix * sy + iy) * sz + iz)]
    if cell < 0:
        return coarse_val[np.uint64(~cell)]
    if cell >= _BLOCK:
        return _descend(dx, dy, dz, layer, cell, table, coarse_val, coarse_brick, bricks)
    mask = (1 << shift) - 1  # one grid below the top: a brick of 2**shift voxels per edge
    local = ((((dx & mask) << shift) | (dy & mask)) << shift) | (dz & mask)
    return bricks[np.uint64(table[row, _BRICK_OFF] + cell + local)]


@jit_inline
def point_lookup(
    x: float,
    y: float,
    z: float,
    layer: int,
    inv_res: float,
    max_val: int,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
) -> float:
    """Log-odds at metric point (x, y, z) read at one layer's depth (NaN = no node or outside the keys)."""
    kx = coord_to_key(x, inv_res, max_val)
    ky = coord_to_key(y, inv_res, max_val)
    kz = coord_to_key(z, inv_res, max_val)
    if kx < 0 or ky < 0 or kz < 0:
        return np.nan
    return _lookup(kx, ky, kz, layer, table, coarse_val, coarse_brick, bricks)


@jit_noalloc
def _sample_kernel(positions, offsets, layer_of_offset, inv_res, max_val, table, coarse_val, coarse_brick, bricks, out):
    for i in range(positions.shape[0]):
        for j in range(offsets.shape[0]):
            out[i, j] = point_lookup(
                positions[i, 0] + offsets[j, 0],
                positions[i, 1] + offsets[j, 1],
                positions[i, 2] + offsets[j, 2],
                layer_of_offset[j],
                inv_res,
                max_val,
                table,
                coarse_val,
                coarse_brick,
                bricks,
            )


@jit_inline
def _cell_blocked(
    cx: int,
    cy: int,
    cz: int,
    tshift: int,
    occ_thres: float,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
) -> bool:
    """Is the layer-0 cell (cx, cy, cz) (keys at its depth) occupied or unknown."""
    # Any finest key inside the cell reads the same node at this depth.
    value = _lookup(cx << tshift, cy << tshift, cz << tshift, 0, table, coarse_val, coarse_brick, bricks)
    return not value < occ_thres  # occupied, or NaN (unknown)


@jit_inline
def segment_blocked(
    start: np.ndarray,
    end: np.ndarray,
    inv_res: float,
    max_val: int,
    tshift: int,
    occ_thres: float,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
    scratch: np.ndarray,
) -> bool:
    """Does the segment touch a voxel of layer 0 that is occupied or unknown (``scratch``: (5, 3) float64)."""
    if dda_start(start, end, inv_res, max_val, tshift, scratch) == 0:  # an end outside the key range
        return True
    mask = 1  # the first cell: as one just entered through a face
    while mask:
        if mask & (mask - 1) == 0:  # through a face: the one cell beyond
            if _cell_blocked(
                int(scratch[0, 0]),
                int(scratch[0, 1]),
                int(scratch[0, 2]),
                tshift,
                occ_thres,
                table,
                coarse_val,
                coarse_brick,
                bricks,
            ):
                return True
        else:  # through an edge or a corner: every cell around it but the one left
            for crossed in range(1, 8):
                if crossed & mask == crossed and _cell_blocked(
                    dda_cell(scratch, mask, crossed, 0),
                    dda_cell(scratch, mask, crossed, 1),
                    dda_cell(scratch, mask, crossed, 2),
                    tshift,
                    occ_thres,
                    table,
                    coarse_val,
                    coarse_brick,
                    bricks,
                ):
                    return True
        mask = dda_next(scratch)
    return False


@jit_inline
def ray_free_fraction(
    origin: np.ndarray,
    vector: np.ndarray,
    inv_res: float,
    max_val: int,
    tshift: int,
    occ_thres: float,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
    cells: np.ndarray,
) -> float:
    """Compiled backend: ``Backend.ray_fractions`` of one ray (``cells``: ``ray_cells``'s work space)."""
    count = ray_cells(origin, vector, inv_res, max_val, tshift, cells)
    if count == 0:
        return 0.0
    for k in range(count):
        if _cell_blocked(
            int(cells[k, 0]),
            int(cells[k, 1]),
            int(cells[k, 2]),
            tshift,
            occ_thres,
            table,
            coarse_val,
            coarse_brick,
            bricks,
        ):
            return cells[k, 3]
    return 1.0


@jit_noalloc
def _rays_kernel(
    origins, vectors, inv_res, max_val, tshift, occ_thres, table, coarse_val, coarse_brick, bricks, cells, out
):
    for i in range(origins.shape[0]):
        for j in range(vectors.shape[0]):
            out[i, j] = ray_free_fraction(
                origins[i],
                vectors[j],
                inv_res,
                max_val,
                tshift,
                occ_thres,
                table,
                coarse_val,
                coarse_brick,
                bricks,
                cells,
            )


@jit_noalloc
def _blocked_kernel(
    starts, ends, inv_res, max_val, tshift, occ_thres, table, coarse_val, coarse_brick, bricks, scratch, out
):
    for i in range(starts.shape[0]):
        out[i] = segment_blocked(
            starts[i], ends[i], inv_res, max_val, tshift, occ_thres, table, coarse_val, coarse_brick, bricks, scratch
        )


@jit
def _node_summary(
    children: np.ndarray, tree_depth: int, inner: np.ndarray, first: np.ndarray, last: np.ndarray
) -> bool:
    """Walk the .ot stream: per depth, count inner nodes, and bound the finest keys its nodes cover.

    ``inner`` (tree_depth + 1,); ``first`` and ``last`` (2, tree_depth + 1, 3), row 0 over
    all nodes of a depth, row 1 over its leaves, start at +big / -1. Returns False if the
    stream does not hold one whole tree.
    """
    # Pending nodes (key at their own depth, depth), the next one on top: at most 7 siblings wait per level.
    stack = np.zeros((8 * (tree_depth + 1), 4), dtype=np.int64)
    top = min(children.shape[0], 1)  # the root, unless the tree is empty
    for record in range(children.shape[0]):
        if top == 0:
            return False
        top -= 1
        level, flags = stack[top, 3], children[record]
        if level > tree_depth:
            return False  # deeper than keys go: not this tree's stream
        shift = tree_depth - level
        for axis in range(3):
            low, high = stack[top, axis] << shift, ((stack[top, axis] + 1) << shift) - 1
            for row in range(2 if flags == 0 else 1):
                first[row, level, axis] = min(first[row, level, axis], low)
                last[row, level, axis] = max(last[row, level, axis], high)
        if flags:
            inner[level] += 1
        x, y, z = stack[top, 0], stack[top, 1], stack[top, 2]
        for child in range(7, -1, -1):  # OctoMap's child order: bit 0 x, bit 1 y, bit 2 z
            if (flags >> child) & 1:
                stack[top, 0], stack[top, 1] = 2 * x + (child & 1), 2 * y + ((child >> 1) & 1)
                stack[top, 2], stack[top, 3] = 2 * z + (child >> 2), level + 1
                top += 1
    return top == 0


@jit
def _fill_layer(
    values: np.ndarray,
    children: np.ndarray,
    tile_values: np.ndarray,
    depths: np.ndarray,
    lo: np.ndarray,
    shape: np.ndarray,
    coarse: np.ndarray,
    bricks: np.ndarray,
) -> bool:
    """Write one query depth's grids (see the section comment) from the .ot stream, in one walk.

    ``depths`` are c_0..c_m; ``tile_values`` the sorted log-odds of the tree's leaves
    (``coarse_val`` without its leading NaN); ``coarse`` starts at -1 (no node) and
    ``bricks`` at NaN. Returns False unless the arrays were exactly the size the tree needs.
    """
    m = depths.shape[0] - 1
    depth = depths[m]
    grid_of = np.empty(depth + 1, dtype=np.int64)  # the grid a node of each depth is written into
    grid = 0
    for k in range(depth + 1):
        grid += depths[grid] < k  # the first grid at or below depth k
        grid_of[k] = grid
    block = np.zeros(m + 1, dtype=np.int64)  # per grid, the block being filled (DFS: the last one made)
    next_coarse, next_brick = shape[0] * shape[1] * shape[2], 0
    stack = np.zeros((8 * 32, 4), dtype=np.int64)  # as in _node_summary (OctoMap trees are <= 16 deep)
    top = min(children.shape[0], 1)
    for record in range(children.shape[0]):
        top -= 1
        x, y, z, k = stack[top, 0], stack[top, 1], stack[top, 2], stack[top, 3]
        flags = children[record]
        # Children are pushed even below the query depth: the walk must step over them.
        for child in range(7, -1, -1):
            if (flags >> child) & 1:
                stack[top, 0], stack[top, 1] = 2 * x + (child & 1), 2 * y + ((child >> 1) & 1)
                stack[top, 2], stack[top, 3] = 2 * z + (child >> 2), k + 1
                top += 1
        if k > depth:
            continue
        grid = grid_of[k]
        answer = flags == 0 or k == depth  # what search(point, depth) returns where it lies
        if not answer and k != depths[grid]:
            continue  # an inner node between grid depths: its children fill its cells
        edge = depths[grid] - k
        span = 1 << edge  # cells of its grid it covers, per axis
        if grid == m:
            cell = 0  # unused: voxels hold log-odds
        elif answer:
            value = values[record]
            cell = -1 if value != value else ~(np.searchsorted(tile_values, value) + 1)
        elif grid + 1 < m:  # an inner node at a grid depth: the block under it
            cell, block[grid + 1] = next_coarse + _BLOCK, next_coarse
            next_coarse += 1 << (3 * (depths[grid + 1] - depths[grid]))
        else:
            cell, block[m] = next_brick, next_brick
            next_brick += 1 << (3 * (depth - depths[grid]))
        side = depths[grid] - depths[grid - 1] if grid else 0
        mask = (1 << side) - 1
        for ax in range(span):
            for ay in range(span):
                for az in range(span):
                    gx, gy, gz = (x << edge) + ax, (y << edge) + ay, (z << edge) + az
                    if grid == 0:
                        at = ((gx - lo[0]) * shape[1] + (gy - lo[1])) * shape[2] + (gz - lo[2])
                    else:
                        at = block[grid] + ((((gx & mask) << side) | (gy & mask)) << side | (gz & mask))
                    if grid == m:
                        bricks[at] = values[record]
                    else:
                        coarse[at] = cell
    return top == 0 and next_coarse == coarse.shape[0] and next_brick == bricks.shape[0]


# One node of the .ot stream: its log-odds and a byte whose bit i says child i exists.
NODE_RECORD = np.dtype([("value", "f4"), ("children", "u1")])


def read_stream(tree: octomap.OcTree) -> np.ndarray:
    """The tree's nodes as records of ``NODE_RECORD``, depth first, from ``tree.write()``.

    That is OctoMap's full ``.ot`` stream (every node's float32 log-odds and a byte of
    child flags), written at C++ speed and without changing the tree (``writeBinary``
    would prune it and round it to max-likelihood).
    """
    stream = tree.write()
    start = stream.find(b"\ndata\n")
    if not stream.startswith(b"# Octomap OcTree file") or start < 0 or (len(stream) - start - 6) % NODE_RECORD.itemsize:
        raise ValueError("map: OctoMap wrote an unexpected .ot stream for this tree")
    return np.frombuffer(stream, dtype=NODE_RECORD, offset=start + 6)


class TreeNodes:
    """A tree's nodes as its .ot stream, and the per-depth facts that lay its compiled grids out."""

    def __init__(self, tree: octomap.OcTree) -> None:
        self.tree_depth = int(tree.getTreeDepth())
        self.records = read_stream(tree)
        children = self.records["children"]
        values = self.records["value"][children == 0]
        # Tiles are leaves; index 0 is "no node". OctoMap has few distinct log-odds, so
        # this table stays small and in cache.
        self.tile_values = np.concatenate([[np.nan], np.unique(values[~np.isnan(values)])]).astype(np.float32)
        self.inner = np.zeros(self.tree_depth + 1, dtype=np.int64)
        self._first = np.full((2, self.tree_depth + 1, 3), np.iinfo(np.int64).max, dtype=np.int64)
        self._last = np.full((2, self.tree_depth + 1, 3), -1, dtype=np.int64)
        if not _node_summary(children, self.tree_depth, self.inner, self._first, self._last):
            raise ValueError("map: the tree's .ot stream does not match its node structure")

    def extent(self, depth: int, cdepth: int) -> tuple[np.ndarray, np.ndarray]:
        """Cell range (lo, shape) at ``cdepth`` that covers every node a search at ``depth`` can return."""
        # The answer nodes: every node at `depth`, and the leaves above it.
        first = np.minimum(self._first[0, depth], self._first[1, :depth].min(axis=0, initial=np.iinfo(np.int64).max))
        last = np.maximum(self._last[0, depth], self._last[1, :depth].max(axis=0, initial=-1))
        if (last < first).any():
            return np.zeros(3, dtype=np.int64), np.ones(3, dtype=np.int64)
        shift = self.tree_depth - cdepth
        return first >> shift, (last >> shift) - (first >> shift) + 1

    def cells(self, depths: Sequence[int]) -> tuple[int, int]:
        """Cells (coarse, bricks) of the grids at ``depths`` = c_0..c_m."""
        coarse = int(np.prod(self.extent(depths[-1], depths[0])[1]))
        coarse += sum(int(self.inner[a]) << (3 * (b - a)) for a, b in zip(depths[:-2], depths[1:-1], strict=True))
        return coarse, int(self.inner[depths[-2]]) << (3 * (depths[-1] - depths[-2]))

    def layout(self, depth: int) -> tuple[int, ...]:
        """The grid depths c_0..c_m for query depth ``depth``: least memory, a grid more only where it halves it."""
        best: dict[int, tuple[int, tuple[int, ...]]] = {}
        for top in range(depth):
            for count in range(min(MAX_LEVELS, depth - top)):  # grids between the top and the voxels
                for middle in itertools.combinations(range(top + 1, depth), count):
                    depths = (top, *middle, depth)
                    cost = 4 * sum(self.cells(depths))  # int32 or float32 cells
                    best[count + 1] = min(best.get(count + 1, (cost, depths)), (cost, depths))
        chosen = best[1]
        for levels in range(2, MAX_LEVELS + 1):
            if levels in best and 2 * best[levels][0] <= chosen[0]:
                chosen = best[levels]
        return chosen[1]


@functools.lru_cache(maxsize=4)
def _tree_nodes(tree: octomap.OcTree) -> TreeNodes:
    """Read once for every depth a backend compiles (5 bytes a node)."""
    return TreeNodes(tree)


class CompiledLayer:
    """The grids of one query depth; offsets in ``coarse`` are relative to this layer's arrays."""

    def __init__(self, nodes: TreeNodes, depth: int) -> None:
        self.depth = depth
        self.depths = nodes.layout(depth)
        self.lo, self.shape = nodes.extent(depth, self.depths[0])
        n_coarse, n_bricks = nodes.cells(self.depths)
        if max(n_coarse, n_bricks) >= _BLOCK:  # offsets are int32, below the flag
            raise ValueError(f"map: the compiled form at depth {depth} would need {n_coarse + n_bricks:,} cells")
        self.tile_values = nodes.tile_values
        self.coarse = np.full(n_coarse, -1, dtype=np.int32)
        self.bricks = np.full(n_bricks, np.nan, dtype=np.float32)
        if not _fill_layer(
            nodes.records["value"],
            nodes.records["children"],
            nodes.tile_values[1:],
            np.array(self.depths, dtype=np.int64),
            self.lo,
            self.shape,
            self.coarse,
            self.bricks,
        ):
            raise ValueError("map: the tree's .ot stream does not match its node structure")

    @property
    def nbytes(self) -> int:
        return self.coarse.nbytes + self.bricks.nbytes


@functools.lru_cache(maxsize=32)
def _compiled_layer(tree: octomap.OcTree, depth: int) -> CompiledLayer:
    return CompiledLayer(_tree_nodes(tree), depth)


class CompiledBackend(Backend):
    """The tree compiled into arrays, read by numba kernels; same answers as OctoMap."""

    def __init__(self, info: TreeInfo, depths: Sequence[int]) -> None:
        super().__init__(info, depths)
        self.layers = [_compiled_layer(info.tree, d) for d in self.depths]
        table = np.zeros((len(self.layers), _TABLE_COLUMNS), dtype=np.int64)
        coarse_off = brick_off = 0
        for row, layer in zip(table, self.layers, strict=True):
            row[_LO : _LO + 3], row[_SHAPE : _SHAPE + 3] = layer.lo, layer.shape
            row[_COARSE_OFF], row[_BRICK_OFF] = coarse_off, brick_off
            row[_TSHIFT] = info.tree_depth - layer.depth
            row[_SHIFTS : _SHIFTS + len(layer.depths)] = layer.depth - np.array(layer.depths)
            coarse_off += layer.coarse.size
            brick_off += layer.bricks.size
        self.table = table
        # One flat array per kind so a kernel gets every layer in a few arguments. The tile
        # values are the tree's, the same for every layer.
        self.coarse_val = self.layers[0].tile_values
        self.coarse_brick = np.concatenate([layer.coarse for layer in self.layers])
        self.bricks = np.concatenate([layer.bricks for layer in self.layers] + [np.empty(0, np.float32)])
        self._layer_of_depth = {d: i for i, d in enumerate(self.depths)}

    def _arrays(self) -> tuple:
        return self.table, self.coarse_val, self.coarse_brick, self.bricks

    def logodds(self, points: np.ndarray, depth: int) -> np.ndarray:
        if depth not in self._layer_of_depth:
            raise ValueError(f"depth {depth} was not compiled (have {self.depths})")
        points = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        layer = np.array([self._layer_of_depth[depth]], dtype=np.int64)
        return self.sample(points, np.zeros((1, 3)), layer)[:, 0]

    def sample(self, positions: np.ndarray, offsets: np.ndarray, layer_of_offset: np.ndarray) -> np.ndarray:
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        out = np.empty((len(positions), len(offsets)), dtype=np.float32)
        _sample_kernel(positions, offsets, layer_of_offset, self.info.inv_res, self.info.max_val, *self._arrays(), out)
        return out

    def blocked(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        info = self.info
        starts, ends = np.ascontiguousarray(starts, dtype=np.float64), np.ascontiguousarray(ends, dtype=np.float64)
        out = np.empty(len(starts), dtype=bool)
        _blocked_kernel(
            starts,
            ends,
            info.inv_res,
            info.max_val,
            info.tree_depth - self.depths[0],
            info.occ_thres_log,
            *self._arrays(),
            np.empty((5, 3)),
            out,
        )
        return out

    def ray_fractions(self, origins: np.ndarray, vectors: np.ndarray) -> np.ndarray:
        info = self.info
        origins, vectors = np.ascontiguousarray(origins, dtype=np.float64), np.ascontiguousarray(vectors, np.float64)
        out = np.empty((len(origins), len(vectors)))
        cells = np.empty((self.ray_bound(vectors), 4))
        tshift = info.tree_depth - self.depths[0]
        _rays_kernel(
            origins, vectors, info.inv_res, info.max_val, tshift, info.occ_thres_log, *self._arrays(), cells, out
        )
        return out

    @property
    def nbytes(self) -> int:
        return self.table.nbytes + self.coarse_val.nbytes + self.coarse_brick.nbytes + self.bricks.nbytes


def make_backend(name: str, tree: octomap.OcTree, depths: Sequence[int]) -> Backend:
    """The backend ``name`` for ``tree``; ``depths[0]`` is the query depth (collisions)."""
    cls = OctomapBackend if choice(name, "backend", BackendName) == BackendName.octomap else CompiledBackend
    return cls(TreeInfo(tree), depths)
