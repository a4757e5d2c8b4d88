"""The navigation task's arithmetic on a batch of agents, as numba kernels.

Each piece (clipping an action into a target, finishing a move once its collision is
known, a reward, an observation value, the goal frames) is one inline function. The
compiled backend runs them, together with its voxel reads, as ONE kernel per step
(``compiled_step``), so a step costs one call from Python whatever the batch size. The
octomap backend cannot be called from numba: it runs the same pieces as small kernels
around its OctoMap queries (``clip_targets``, ``finish_moves``, ``observation_values``,
``write_goals``). Both backends, and any batch size, therefore compute the same
numbers with the same floating-point operations.

Agent state is one (6, n, 3) float64 array: rows ``POS``, ``GOAL``, ``FROZEN`` (the desired
goal frozen at reset, goal frame ``thesis``), ``STEP`` (the last step taken, in max steps,
0 after a collision), ``ORIGIN`` (where the episode started, goal frame ``start``) and
``SCALE`` (column 0: the factor ``2**level`` of scale-invariant stepping where the agent
is, written with its observation; 1 without it). Per-agent step results are two arrays:
``values`` (2, n) float64 = (reward, distance) and ``flags`` (3, n) bool = (terminated,
success, collision), whose rows are contiguous views; ``terminated`` is a success (unless
the task goes on after one) or a collision that ends the episode. Actions and the
observation outputs (observation (n, m), achieved and desired goal (n, 3)) may come with or
without their batch axis (C-contiguous either way), so that a single env passes its own
(m,) and (3,) arrays.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from envs.query import point_lookup, ray_free_fraction, segment_blocked
from envs.raycast import box_exit, jit, jit_inline, jit_noalloc

POS, GOAL, FROZEN, STEP, ORIGIN, SCALE = 0, 1, 2, 3, 4, 5
REWARD, DISTANCE = 0, 1
TERMINATED, SUCCESS, COLLISION = 0, 1, 2
# Goal frames as kernel codes, in NavigationTask's order.
THESIS, RELATIVE, ABSOLUTE, START = 0, 1, 2, 3
# Collision modes as kernel codes, in envs.options.CollisionMode's order.
STAY, ADVANCE, SLIDE = 0, 1, 2
# Observation types as kernel codes, in envs.options.ObservationType's order.
CONTINUOUS, DISCRETE, RAYCAST = 0, 1, 2
# A blocked move that advances ends within 2**-BISECTIONS of its length before what it hit.
BISECTIONS = 10


@jit_inline
def _observation_value(logodds: float, discrete: bool, threshold: float) -> float:
    """One observation entry from a node's log-odds (NaN = no node, seen as 1)."""
    if np.isnan(logodds):
        return 1.0
    if discrete:
        return 1.0 if logodds >= threshold else 0.0
    # OctoMap's probability(): 1 - 1 / (1 + exp(logodds)), in double.
    return 1.0 - 1.0 / (1.0 + np.exp(np.float64(logodds)))


@jit_inline
def _write_goals(
    i: int, state: np.ndarray, frame: int, step_size: float, achieved: np.ndarray, desired: np.ndarray
) -> None:
    """Agent i's achieved and desired goal in the goal frame, as float32 (what it observes)."""
    for a in range(3):
        if frame == ABSOLUTE:
            achieved[i, a] = state[POS, i, a] / step_size
            desired[i, a] = state[GOAL, i, a] / step_size
        elif frame == START:
            achieved[i, a] = (state[POS, i, a] - state[ORIGIN, i, a]) / step_size
            desired[i, a] = (state[GOAL, i, a] - state[ORIGIN, i, a]) / step_size
        else:
            achieved[i, a] = state[STEP, i, a]
            if frame == THESIS:
                desired[i, a] = state[FROZEN, i, a]  # read once per episode by the thesis's agent
            else:
                desired[i, a] = (state[GOAL, i, a] - state[POS, i, a]) / step_size


@jit_inline
def _reward(
    ax: float,
    ay: float,
    az: float,
    dx: float,
    dy: float,
    dz: float,
    step_size: float,
    threshold: float,
    dense: bool,
    frame: int,
) -> float:
    """Reward for achieving (ax, ay, az) when (dx, dy, dz) was desired (goal-space units)."""
    ex, ey, ez = ax - dx, ay - dy, az - dz
    distance = np.sqrt(ex * ex + ey * ey + ez * ez) * step_size  # numpy's norm sums in this order
    if dense:
        return -distance
    reached = distance <= threshold
    if frame == THESIS or frame == RELATIVE:  # their achieved goal is the last step
        reached = reached and (ax != 0.0 or ay != 0.0 or az != 0.0)  # standing still is no step taken
    return 0.0 if reached else -1.0


@jit_inline
def _clip_target(
    i: int, state: np.ndarray, actions: np.ndarray, step_size: float, act: np.ndarray, target: np.ndarray
) -> None:
    """Agent i's action clipped to the action box (into ``act``) and the point it aims at."""
    for a in range(3):
        act[a] = min(max(actions[i, a], -1.0), 1.0)
        target[a] = state[POS, i, a] + act[a] * step_size


@jit_inline
def _finish_move(
    i: int,
    collided: bool,
    act: np.ndarray,
    target: np.ndarray,
    state: np.ndarray,
    step_size: float,
    threshold: float,
    dense: bool,
    frame: int,
    end_on_collision: bool,
    end_on_success: bool,
    stay: bool,
    achieved: np.ndarray,
    desired: np.ndarray,
    values: np.ndarray,
    flags: np.ndarray,
) -> None:
    """Move agent i to ``target`` (or keep it in place after a collision if ``stay``), then
    write its goals, reward, distance and flags. ``act`` is the step in units of the step
    it took (``step_size`` times agent i's scale)."""
    # The reward is for the goal the agent saw when it acted (its observation's desired goal).
    _write_goals(i, state, frame, step_size, achieved, desired)
    dx, dy, dz = np.float64(desired[i, 0]), np.float64(desired[i, 1]), np.float64(desired[i, 2])
    kept = collided and stay
    scale = state[SCALE, i, 0]
    for a in range(3):
        if not kept:
            state[POS, i, a] = target[a]
        state[STEP, i, a] = 0.0 if kept else act[a] * scale
    _write_goals(i, state, frame, step_size, achieved, desired)
    ex = state[POS, i, 0] - state[GOAL, i, 0]
    ey = state[POS, i, 1] - state[GOAL, i, 1]
    ez = state[POS, i, 2] - state[GOAL, i, 2]
    distance = np.sqrt(ex * ex + ey * ey + ez * ez)
    success = distance <= threshold
    values[REWARD, i] = _reward(
        np.float64(achieved[i, 0]),
        np.float64(achieved[i, 1]),
        np.float64(achieved[i, 2]),
        dx,
        dy,
        dz,
        step_size,
        threshold,
        dense,
        frame,
    )
    values[DISTANCE, i] = distance
    flags[TERMINATED, i] = (success and end_on_success) or (collided and end_on_collision)
    flags[SUCCESS, i] = success
    flags[COLLISION, i] = collided


@jit_inline
def _inside(point: np.ndarray, bounds: np.ndarray) -> bool:
    """Inside the map's metric bounds (a (2, 3) min/max box)."""
    for a in range(3):
        if not bounds[0, a] <= point[a] <= bounds[1, a]:
            return False
    return True


@jit_inline
def _along(start: np.ndarray, delta: np.ndarray, t: float, out: np.ndarray) -> None:
    """``out = start + t * delta``, the point a fraction t along a move (``out`` may be ``start``)."""
    for a in range(3):
        out[a] = start[a] + t * delta[a]


@jit_inline
def _segment_free(
    start: np.ndarray,
    end: np.ndarray,
    consts: np.ndarray,
    codes: np.ndarray,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
    dda: np.ndarray,
) -> bool:
    """Compiled backend: the move stays inside the map's bounds (a box: its ends suffice) and
    touches no occupied or unknown voxel (``dda``: (5, 3) float64 work space)."""
    bounds = consts[_BOUNDS : _BOUNDS + 6].reshape((2, 3))
    return (
        _inside(start, bounds)
        and _inside(end, bounds)
        and not segment_blocked(
            start,
            end,
            consts[_INV_RES],
            codes[_MAX_VAL],
            codes[_TSHIFT],
            consts[_OCC_THRES],
            table,
            coarse_val,
            coarse_brick,
            bricks,
            dda,
        )
    )


# Not inlined: blocked moves are rare next to steps, and each copy of segment_blocked's walk
# costs compile time.
@jit_noalloc
def _free_fraction(start, delta, consts, codes, table, coarse_val, coarse_brick, bricks, dda, probe):
    """The largest t (1, or else a multiple of 2**-BISECTIONS, 0 if none) for which the move
    from ``start`` by ``t * delta`` is free: t = 1 first, then bisection (a free segment's
    every prefix is free). ``blocked_moves`` is its twin on the octomap backend."""
    lo, hi, t = 0.0, 1.0, 1.0
    for k in range(BISECTIONS + 1):
        _along(start, delta, t, probe)
        if _segment_free(start, probe, consts, codes, table, coarse_val, coarse_brick, bricks, dda):
            if k == 0:
                return 1.0
            lo = t
        else:
            hi = t
        t = 0.5 * (lo + hi)
    return lo


@jit_noalloc
def _blocked_move(i, state, consts, codes, table, coarse_val, coarse_brick, bricks, scratch):
    """Where agent i's blocked move to ``scratch[6]`` ends with collision mode ADVANCE or
    SLIDE: rewrites that target and the step ``scratch[5]`` it took (in step-size units).

    ADVANCE goes as far along the move as free space allows. SLIDE then spends what is left
    of each axis's component on that axis alone, in the order x, y, z: voxels are
    axis-aligned, so this slides along the face (or edge) it hit.
    """
    dda, act, target = scratch[:5], scratch[5], scratch[6]
    delta, point, probe, axis_delta = scratch[7], scratch[8], scratch[9], scratch[10]
    voxels = (table, coarse_val, coarse_brick, bricks)
    start = state[POS, i]
    for a in range(3):
        delta[a] = target[a] - start[a]
    t = _free_fraction(start, delta, consts, codes, *voxels, dda, probe)
    _along(start, delta, t, point)
    if codes[_COLLISION] == SLIDE:
        for axis in range(3):
            for a in range(3):
                axis_delta[a] = 0.0
            axis_delta[axis] = delta[axis] - t * delta[axis]
            _along(point, axis_delta, _free_fraction(point, axis_delta, consts, codes, *voxels, dda, probe), point)
    for a in range(3):
        target[a] = point[a]
        act[a] = (point[a] - start[a]) / (consts[_STEP_SIZE] * state[SCALE, i, 0])


@jit_inline
def _idle(i: int, values: np.ndarray, flags: np.ndarray) -> None:
    """Results of an agent that does not step (it resets instead): all zero."""
    values[REWARD, i] = values[DISTANCE, i] = 0.0
    flags[TERMINATED, i] = flags[SUCCESS, i] = flags[COLLISION, i] = False


# A task's constants travel as two small arrays: numba's dispatch costs ~50 ns per
# argument, as much as the whole step of one agent, so a step call takes few of them.
_STEP_SIZE, _THRESHOLD, _INV_RES, _OCC_THRES, _BOUNDS, _RAY_RANGE = 0, 1, 2, 3, 4, 10  # float64 consts[4:10] = bounds
_DENSE, _FRAME, _END_ON_COLLISION, _OBSERVATION, _MAX_VAL, _TSHIFT, _END_ON_SUCCESS, _COLLISION, _LEVELS = range(9)


def pack_constants(
    step_size: float,
    threshold: float,
    dense: bool,
    frame: int,
    end_on_collision: bool,
    observation: int,
    bounds: np.ndarray,
    ray_range: float = 1.0,
    inv_res: float = 0.0,
    max_val: int = 0,
    tshift: int = 0,
    occ_thres: float = 0.0,
    end_on_success: bool = True,
    collision: int = STAY,
    step_levels: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """(consts, codes) for the kernels below; the map's key constants matter to the compiled backend only.
    ``end_on_success`` False: success does not terminate the episode (``terminate_on_success``).
    ``observation``: CONTINUOUS, DISCRETE or RAYCAST, whose rays are ``ray_range`` steps long.
    ``collision``: what a blocked move does (STAY, ADVANCE or SLIDE). ``step_levels``: how
    many depths coarser scale-invariant stepping may go (0: off)."""
    # occ_thres is a float32; as a float64 it compares with float32 log-odds exactly as before.
    consts = np.array(
        [step_size, threshold, inv_res, occ_thres, *np.asarray(bounds, dtype=np.float64).ravel(), ray_range]
    )
    codes = np.array(
        [dense, frame, end_on_collision, observation, max_val, tshift, end_on_success, collision, step_levels],
        dtype=np.int64,
    )
    return consts, codes


@jit_inline
def _task_constants(consts: np.ndarray, codes: np.ndarray) -> tuple:
    """(step_size, threshold, dense, frame, end_on_collision, end_on_success, collision mode)
    from the packed constants."""
    return (
        consts[_STEP_SIZE],
        consts[_THRESHOLD],
        codes[_DENSE] != 0,
        codes[_FRAME],
        codes[_END_ON_COLLISION] != 0,
        codes[_END_ON_SUCCESS] != 0,
        codes[_COLLISION],
    )


@jit_inline
def _scale_level(
    i: int,
    state: np.ndarray,
    consts: np.ndarray,
    codes: np.ndarray,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
) -> int:
    """Scale-invariant stepping: how many depths above the query depth, up to the task's
    levels, the node at agent i's position is free (``OctreeWorld.scale_levels``)."""
    level = 0
    while level < codes[_LEVELS]:
        value = point_lookup(
            state[POS, i, 0],
            state[POS, i, 1],
            state[POS, i, 2],
            level + 1,  # layer k is read at depth d - k
            consts[_INV_RES],
            codes[_MAX_VAL],
            table,
            coarse_val,
            coarse_brick,
            bricks,
        )
        if not value < consts[_OCC_THRES]:  # occupied, or NaN (unknown)
            break
        level += 1
    return level


@jit_inline
def _observe_compiled(
    i: int,
    state: np.ndarray,
    consts: np.ndarray,
    codes: np.ndarray,
    offsets: np.ndarray,
    layer_of_offset: np.ndarray,
    table: np.ndarray,
    coarse_val: np.ndarray,
    coarse_brick: np.ndarray,
    bricks: np.ndarray,
    cells: np.ndarray,
    vector: np.ndarray,
    observation: np.ndarray,
) -> None:
    """Agent i's observation row, read from the compiled backend (``offsets``: the rays'
    vectors with observation type RAYCAST; ``cells``: their walk's work space; ``vector``:
    (3,) float64 work space), and its scale where it stands (row ``SCALE``). With
    scale-invariant stepping the pattern is ``scale`` times larger, read ``level`` depths
    coarser, and the row ends with ``1 / scale``."""
    inv_res, occ_thres, max_val = consts[_INV_RES], consts[_OCC_THRES], codes[_MAX_VAL]
    level = _scale_level(i, state, consts, codes, table, coarse_val, coarse_brick, bricks)
    scale = np.float64(1 << level)
    state[SCALE, i, 0] = scale
    m = offsets.shape[0]
    if codes[_LEVELS] > 0:
        observation[i, m] = 1.0 / scale
    if codes[_OBSERVATION] == RAYCAST:
        bounds = consts[_BOUNDS : _BOUNDS + 6].reshape((2, 3))
        for j in range(m):
            for a in range(3):
                vector[a] = offsets[j, a] * scale
            fraction = ray_free_fraction(
                state[POS, i],
                vector,
                inv_res,
                max_val,
                codes[_TSHIFT],
                occ_thres,
                table,
                coarse_val,
                coarse_brick,
                bricks,
                cells,
            )
            # Steps of free space along ray j: OctreeWorld.ray_fractions times the range, as on the octomap backend.
            observation[i, j] = min(fraction, box_exit(state[POS, i], vector, bounds)) * consts[_RAY_RANGE]
        return
    discrete = codes[_OBSERVATION] == DISCRETE
    for j in range(m):
        logodds = point_lookup(
            state[POS, i, 0] + offsets[j, 0] * scale,
            state[POS, i, 1] + offsets[j, 1] * scale,
            state[POS, i, 2] + offsets[j, 2] * scale,
            layer_of_offset[j] + level,
            inv_res,
            max_val,
            table,
            coarse_val,
            coarse_brick,
            bricks,
        )
        observation[i, j] = _observation_value(logodds, discrete, occ_thres)


@jit_noalloc
def compiled_step(
    active,
    state,
    actions,
    consts,
    codes,
    offsets,
    layer_of_offset,
    table,
    coarse_val,
    coarse_brick,
    bricks,
    cells,
    vector,
    observation,
    achieved,
    desired,
    values,
    flags,
    scratch,
):
    """One step of every active agent on the compiled backend: move, collide, reward, observe.

    ``actions`` is any C-contiguous float64 array of n * 3 values; ``scratch`` is (11, 3)
    float64. Writes the outputs (observation rows of inactive agents are left as they are)
    and returns False, before changing anything, if an action is not finite.
    """
    n = state.shape[1]
    actions = actions.reshape((n, 3))
    observation = observation.reshape((n, offsets.shape[0] + (1 if codes[_LEVELS] > 0 else 0)))
    achieved, desired = achieved.reshape((n, 3)), desired.reshape((n, 3))
    for i in range(n):
        for a in range(3):
            if not np.isfinite(actions[i, a]):
                return False
    step_size, threshold, dense, frame, end_on_collision, end_on_success, mode = _task_constants(consts, codes)
    dda, act, target = scratch[:5], scratch[5], scratch[6]
    for i in range(n):
        if not active[i]:
            _idle(i, values, flags)
            continue
        _clip_target(i, state, actions, step_size * state[SCALE, i, 0], act, target)
        collided = not _segment_free(state[POS, i], target, consts, codes, table, coarse_val, coarse_brick, bricks, dda)
        if collided and mode != STAY:
            _blocked_move(i, state, consts, codes, table, coarse_val, coarse_brick, bricks, scratch)
        _finish_move(
            i,
            collided,
            act,
            target,
            state,
            step_size,
            threshold,
            dense,
            frame,
            end_on_collision,
            end_on_success,
            mode == STAY,
            achieved,
            desired,
            values,
            flags,
        )
        _observe_compiled(
            i,
            state,
            consts,
            codes,
            offsets,
            layer_of_offset,
            table,
            coarse_val,
            coarse_brick,
            bricks,
            cells,
            vector,
            observation,
        )
    return True


@jit_noalloc
def compiled_observe(
    indices,
    state,
    consts,
    codes,
    offsets,
    layer_of_offset,
    table,
    coarse_val,
    coarse_brick,
    bricks,
    cells,
    vector,
    observation,
    achieved,
    desired,
):
    """The observation and goals of agents ``indices`` on the compiled backend (after a reset)."""
    n = state.shape[1]
    observation = observation.reshape((n, offsets.shape[0] + (1 if codes[_LEVELS] > 0 else 0)))
    achieved, desired = achieved.reshape((n, 3)), desired.reshape((n, 3))
    frame, step_size = codes[_FRAME], consts[_STEP_SIZE]
    for i in indices:
        _write_goals(i, state, frame, step_size, achieved, desired)
        _observe_compiled(
            i,
            state,
            consts,
            codes,
            offsets,
            layer_of_offset,
            table,
            coarse_val,
            coarse_brick,
            bricks,
            cells,
            vector,
            observation,
        )


@jit
def clip_targets(active, state, actions, consts):
    """Octomap backend, before its collision queries: (clipped actions, targets), or None if not finite."""
    n = state.shape[1]
    actions = actions.reshape((n, 3))
    for i in range(n):
        for a in range(3):
            if not np.isfinite(actions[i, a]):
                return None
    acts, targets = np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(n):
        if active[i]:
            _clip_target(i, state, actions, consts[_STEP_SIZE] * state[SCALE, i, 0], acts[i], targets[i])
    return acts, targets


def blocked_moves(
    starts: np.ndarray, targets: np.ndarray, mode: int, step_sizes: np.ndarray, collides: Callable
) -> tuple[np.ndarray, np.ndarray]:
    """Octomap backend: ``_blocked_move`` on a batch, (ends, steps taken in units of each
    agent's ``step_sizes``), with ``collides(starts, ends)`` as its query; the same operations
    in the same order."""

    def free_fraction(origin: np.ndarray, delta: np.ndarray) -> np.ndarray:
        lo, hi, t = np.zeros(len(origin)), np.ones(len(origin)), np.ones(len(origin))
        for _ in range(BISECTIONS + 1):  # t = 1 first (once free, it stays at 1), then bisection
            free = ~collides(origin, origin + t[:, None] * delta)
            lo, hi = np.where(free, t, lo), np.where(free, hi, t)
            t = 0.5 * (lo + hi)
        return lo

    delta = targets - starts
    t = free_fraction(starts, delta)
    ends = starts + t[:, None] * delta
    if mode == SLIDE:
        for axis in range(3):
            axis_delta = np.zeros_like(delta)
            axis_delta[:, axis] = delta[:, axis] - t * delta[:, axis]
            ends = ends + free_fraction(ends, axis_delta)[:, None] * axis_delta
    return ends, (ends - starts) / step_sizes[:, None]


@jit
def finish_moves(active, collided, acts, targets, state, consts, codes, achieved, desired, values, flags):
    """Octomap backend, after its collision queries: the rest of ``compiled_step`` but the observation."""
    n = state.shape[1]
    achieved, desired = achieved.reshape((n, 3)), desired.reshape((n, 3))
    step_size, threshold, dense, frame, end_on_collision, end_on_success, mode = _task_constants(consts, codes)
    for i in range(n):
        if active[i]:
            _finish_move(
                i,
                collided[i],
                acts[i],
                targets[i],
                state,
                step_size,
                threshold,
                dense,
                frame,
                end_on_collision,
                end_on_success,
                mode == STAY,
                achieved,
                desired,
                values,
                flags,
            )
        else:
            _idle(i, values, flags)


@jit
def observation_values(logodds, discrete, threshold):
    """Observations from the (n, m) log-odds a backend read (``OctreeWorld.observe``), float32."""
    out = np.empty(logodds.shape, dtype=np.float32)
    for i in range(logodds.shape[0]):
        for j in range(logodds.shape[1]):
            out[i, j] = _observation_value(logodds[i, j], discrete, threshold)
    return out


@jit
def write_goals(indices, state, consts, codes, achieved, desired):
    """Achieved and desired goals of agents ``indices`` (octomap backend, after a reset)."""
    n = state.shape[1]
    achieved, desired = achieved.reshape((n, 3)), desired.reshape((n, 3))
    for i in indices:
        _write_goals(i, state, codes[_FRAME], consts[_STEP_SIZE], achieved, desired)


@jit_noalloc
def start_episode(state, i, start, goal, consts):
    """Agent i's state at the start of an episode; the thesis frame's desired goal is frozen here."""
    for a in range(3):
        state[POS, i, a], state[GOAL, i, a], state[ORIGIN, i, a] = start[a], goal[a], start[a]
        state[FROZEN, i, a] = (goal[a] - start[a]) / consts[_STEP_SIZE]
        state[STEP, i, a] = 0.0
    state[SCALE, i, 0] = 1.0  # until its observation reads the scale where it starts


@jit
def rewards(achieved, desired, consts, codes):
    """``compute_reward`` on (k, 3) float64 goals: the reward a step gives, for any goals."""
    step_size, threshold, dense, frame, _, _, _ = _task_constants(consts, codes)
    out = np.empty(achieved.shape[0])
    for k in range(achieved.shape[0]):
        out[k] = _reward(
            achieved[k, 0],
            achieved[k, 1],
            achieved[k, 2],
            desired[k, 0],
            desired[k, 1],
            desired[k, 2],
            step_size,
            threshold,
            dense,
            frame,
        )
    return out
