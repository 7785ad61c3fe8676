# SPDX-License-Identifier: MIT
"""The grid pass of a boundary-line stage (numba): Bellman minimum and line-search codes.

:func:`line_rows` is the Bellman minimum at the grid nodes over a block's
evaluation (:mod:`hevopt.dp.engine.line_reuse`): the interior landing rule of the
boundary lines (``kernels._line_interior``), the cubic of
:func:`hevopt.dp.engine.costtogo.cubic.catmull_rom` on top, the stage cost added and the first
minimum kept. The same pass can write a one-byte code per landing (below,
inside, above the lines, usable), and :func:`status_line_candidates`, step 1 of
the line search for a map whose slots share one pair of lines, reads those codes
instead of the landings: :func:`hevopt.dp.engine._kernels.lines.slot_line_candidates`'s
result bit for bit, with the stored landings read once per stage.
:func:`line_rows` runs on row chunks in threads (``DPOptions.kernel_threads``)
above :data:`THREADED_MIN_POINTS` pairs. Compiled on first use by the project's
registry (:mod:`hevopt.dp.jit`), whose :data:`~hevopt.dp.kernels.AVAILABLE`
switch applies; ``CALLS`` counts the calls (tests check that the passes ran).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine import reuse
from hevopt.dp.engine._kernels import lines as line_kernels
from hevopt.dp.engine._kernels.lines import candidate_dict, candidate_outputs
from hevopt.dp.jit import KernelRegistry

CALLS: Counter = Counter()
# False: the flagged rows take numpy's general rule instead of general_fix (the tests
# compare the two)
ENABLED = True

# a stage pass with fewer (state, control) pairs stays on one thread: waking a worker
# costs 50 us to 0.3 ms on a shared 2-core machine, so two threads lost on the
# 2001 x 101 benchmark (a 0.6 ms pass) and won 10 to 25 % at 4001 x 201
THREADED_MIN_POINTS = 2**18
CUBIC_POINT_WEIGHT = 4

# the helpers are kernels.py's, compiled here from their Python source by the project's
# registry on first use
_locate = getattr(kernels._locate, "py_func", kernels._locate)
_weights = getattr(kernels._weights, "py_func", kernels._weights)
_cubic_1d = getattr(kernels._cubic_1d, "py_func", kernels._cubic_1d)
_catmull_rom_sum = getattr(kernels._catmull_rom_sum, "py_func", kernels._catmull_rom_sum)
_line_interior = getattr(kernels._line_interior, "py_func", kernels._line_interior)
# and line_kernels.py's crossing rules, shared with the candidate searches there
_crossing = getattr(line_kernels._crossing, "py_func", line_kernels._crossing)
_cell_estimate = getattr(line_kernels._cell_estimate, "py_func", line_kernels._cell_estimate)
_keep_crossing = getattr(line_kernels._keep_crossing, "py_func", line_kernels._keep_crossing)
_extreme_point = getattr(line_kernels._extreme_point, "py_func", line_kernels._extreme_point)
_cell_target = getattr(line_kernels._cell_target, "py_func", line_kernels._cell_target)
_start_slot = getattr(line_kernels._start_slot, "py_func", line_kernels._start_slot)
# and the general landing rule of one slot (the landings next to a line)
general_one_slot_into = getattr(
    line_kernels.general_one_slot_into, "py_func", line_kernels.general_one_slot_into
)
_REGISTRY = KernelRegistry(
    globals(),
    [
        "_locate",
        "_weights",
        "_cubic_1d",
        "_catmull_rom_sum",
        "_line_interior",
        *line_kernels.CROSSING_RULES,
        "general_one_slot_into",
    ],
    inline={"_locate", "_line_interior", "_catmull_rom_sum", *line_kernels.CROSSING_RULES},
    # the crossing rules call each other by their names in line_kernels' namespace:
    # those must be compiled before these copies are (a fresh cache failed otherwise)
    before=(kernels._compiled, line_kernels.compile_kernels),
)


@_REGISTRY.kernel
def _line_rows(landing, table, rule, first, last, out, lines):
    # rows first..last-1: kernels._line_landing's interior rule, the cubic of cubic.catmull_rom
    # there (kernels._cubic_1d, located by kernels._locate as interp.locate), the stage cost
    # added and the first minimum kept, as backward._plain_minimum does in numpy; with
    # lines[0], also the landing's code of the line search (_slot_columns' codes for the
    # same lines and tolerance, -3 where the general rule decides), so that the search
    # never reads the landings again
    y, slot, feasible, cost = landing
    values, usable, usable4 = table
    n, origin, inv_step, lower, upper, tol, first_in, last_in, cubic = rule
    q, slow, row_slow, best, best_q = out
    with_status, raw, status, grid_first, grid_last = lines
    n_u = y.shape[1]
    multi = values.size > n
    low_tol, high_tol = lower - tol, upper + tol
    index = np.empty(1, dtype=np.int64)
    frac = np.empty(1)
    w = np.empty((2, 4))
    for r in range(first, last):
        row_best, row_q = 0, np.inf
        for c in range(n_u):
            qv = np.inf
            v = y[r, c]
            ok = feasible[r, c]
            code = -1
            if ok and v >= low_tol and v <= high_tol:
                base = slot[r, c] * n if multi else 0
                value, interior = _line_interior(
                    v, base, values, n, origin, inv_step, first_in, last_in
                )
                if not interior:
                    slow[r, c] = True  # next to a line or an infinite node: the general rule
                    row_slow[r] = True
                    code = -3
                else:
                    if cubic:
                        # the four-node stencil first where its nodes are usable (one look-up:
                        # 3x faster than testing them); _cubic_1d tries it again, then the
                        # three-node ones, when it fails
                        _locate(v, origin, inv_step, n, index, frac, 0)
                        i0, t0 = index[0], frac[0]
                        smooth = np.inf
                        if i0 >= 1 and i0 + 3 <= n and usable4[base + i0]:
                            smooth = _catmull_rom_sum(values, base + i0 - 1, t0)
                        if not np.isfinite(smooth):
                            smooth = _cubic_1d(values, usable, base, (i0, t0, n, 1), value, w)
                        value = smooth
                    qv = cost[r, c] + value
                    code = 1 if np.isfinite(qv) else -1
            elif ok:
                code = 2 if v > high_tol else 0  # outside the band: below or above
            q[r, c] = qv
            if qv < row_q:
                row_q = qv
                row_best = c
            if with_status:
                if ok and code != -3 and (v == grid_first or v == grid_last):
                    # clamped at a grid end: the codes of the unclamped landing, in
                    # _slot_columns' order (below, usable, above)
                    vr = raw[r, c]
                    code = -1
                    if vr < low_tol:
                        code = 0
                    if np.isfinite(qv):
                        code = 1
                    if vr > high_tol:
                        code = 2
                status[r, c] = code
        best[r] = row_best
        best_q[r] = row_q


@_REGISTRY.kernel(error_model="numpy")
def _status_columns(grid, landing, lines, out):
    # _slot_columns from the codes of _line_rows (status[si * n + i, j]) for one finite pair
    # of lines common to every slot: equal bands wherever both nodes are path-feasible, and
    # a code >= 0 implies a path-feasible node, so the crossing test reads the codes alone
    # (a cell with equal codes crosses no line); the same operations otherwise.
    # landing: (raw, status, feasible); out: candidate_outputs
    raw, status, feasible = landing
    target, ya, yb = out[2], out[3], out[4]
    low_c, high_c = lines
    n = grid.size
    s = status.shape[0] // n
    n_u = status.shape[1]
    node_low = np.empty(n_u)
    node_high = np.empty(n_u)
    pick = np.empty((2, n_u), dtype=np.int64)
    best = np.empty((2, n_u))
    nan_seen = np.empty((2, n_u), dtype=np.bool_)
    search = (node_low, node_high, pick, best, nan_seen)
    for si in range(s):
        row0 = si * n
        _start_slot(node_low, node_high, pick, best, nan_seen)
        for i in range(n):
            # node i, then the cell (i - 1, i): each row of codes is read once
            ra = row0 + i - 1
            for j in range(n_u):
                sb = status[ra + 1, j]
                if sb == 1:
                    node_low[j] = min(node_low[j], grid[i])
                    node_high[j] = max(node_high[j], grid[i])
                if i == 0:
                    continue
                sa = status[ra, j]
                if sa < 0 or sb < 0 or sa == sb:
                    continue
                for side in range(2):
                    to_low, to_high = _crossing(sa, sb, side)
                    if not (to_low or to_high) or nan_seen[side, j]:
                        continue
                    aim = low_c if to_low else high_c
                    estimate = _cell_estimate(aim, raw[ra, j], raw[ra + 1, j], grid[i - 1], grid[i])
                    _keep_crossing(side, j, i - 1, estimate, pick, best, nan_seen)
        for j in range(n_u):
            for side in range(2):
                at = _extreme_point(side, si, j, search, out)
                # the line value and landings at the picked cell (cell 0 when none crossed)
                sa, sb = status[row0 + at, j], status[row0 + at + 1, j]
                lo_a, lo_b, hi_a, hi_b = np.nan, np.nan, np.nan, np.nan
                if feasible[row0 + at, j]:
                    lo_a, hi_a = low_c, high_c
                if feasible[row0 + at + 1, j]:
                    lo_b, hi_b = low_c, high_c
                target[side, si, j] = _cell_target(sa, sb, lo_a, lo_b, hi_a, hi_b, side)
                ya[side, si, j] = raw[row0 + at, j]
                yb[side, si, j] = raw[row0 + at + 1, j]


def status_line_candidates(grid, raw, status, feasible, lines) -> dict[str, np.ndarray]:
    """:func:`slot_line_candidates` from the status codes :func:`line_rows` wrote.

    For a map whose slots share one finite pair of lines (where
    :func:`line_rows` applies): the result is :func:`slot_line_candidates` on
    the same landings and full costs, bit for bit, read from the one-byte codes
    instead of the landings. Needs ``grid.size >= 2``.

    Parameters
    ----------
    grid : numpy.ndarray
        The continuous grid (``n`` nodes).
    raw : numpy.ndarray
        Unclamped landing state ``(s * n, n_controls)`` (rows slot by slot).
    status : numpy.ndarray of int8
        The codes of each landing: -1 unusable, 0 below the lower line, 1
        usable (finite full cost), 2 above the upper line; same shape.
    feasible : numpy.ndarray of bool
        Path feasibility, same shape.
    lines : tuple
        ``(lower, upper)``: the lines of every slot of the next stage.
    """
    _REGISTRY.compile()
    CALLS["status_line_candidates"] += 1
    s = status.shape[0] // grid.size
    out = candidate_outputs((s, grid.size, status.shape[1]))
    grid = np.ascontiguousarray(grid, dtype=float)
    _status_columns(grid, (raw, status, feasible), lines, out)
    return candidate_dict(*out)


def line_rows(landing, table, rule, first, last, out, threads: int = 1, lines=None) -> None:
    """Bellman minimum of the rows from ``first`` to ``last`` (excluded) over a line map's interior.

    Parameters
    ----------
    landing : tuple
        ``(y, slot, feasible, cost)``, each ``(rows, n_u)``: the clamped landing
        state, its slot (int64), the path feasibility and the stage cost.
    table : tuple
        ``(values, usable, usable4)``: the flat table of the next map, the nodes
        its cubic may use (finite and between the lines) and the cells ``i``
        whose four-node stencil (nodes ``i - 1`` to ``i + 2`` of the slot) has
        only usable nodes.
    rule : tuple
        ``(n, origin, inv_step, lower, upper, tol, first_in, last_in, cubic)``:
        :meth:`hevopt.dp.engine.costtogo.line.LineCostToGo.kernel_arguments` without its
        table, and whether the cubic applies.
    first, last : int
        Row range.
    out : tuple
        ``(q, slow, row_slow, best, best_q)``: full costs ``(rows, n_u)``
        (``+inf`` where infeasible or slow), the landings left to the general
        rule and the rows holding one (set to True there, never cleared), argmin
        and minimum per row (valid on rows without a slow landing).
    threads : int
        Threads over row chunks (rows are independent, so the split does not
        change a number); one below :data:`THREADED_MIN_POINTS` pairs (a cubic
        pair counts :data:`CUBIC_POINT_WEIGHT`).
    lines : tuple, optional
        ``(raw, status, grid_first, grid_last)``: also write the status codes of
        :func:`status_line_candidates` into ``status`` (int8, ``(rows, n_u)``),
        for a line search with the map's own lines and tolerance, from the
        unclamped landings ``raw`` where a landing is clamped to a grid end;
        -3 marks the landings left to the general rule (whose code follows
        from their cost).
    """
    _REGISTRY.compile()
    CALLS["line_rows"] += 1
    if lines is None:
        lines = (False, np.empty((1, 1)), np.empty((1, 1), dtype=np.int8), 0.0, 0.0)
    else:
        lines = (True, lines[0], lines[1], float(lines[2]), float(lines[3]))

    def chunk(a: int, b: int) -> None:
        _line_rows(landing, table, rule, first + a, first + b, out, lines)

    n_rows = last - first
    # a cubic landing costs about three linear ones (the stencil): threads pay sooner
    weight = CUBIC_POINT_WEIGHT if rule[-1] else 1
    threads = threads if weight * n_rows * landing[0].shape[1] >= THREADED_MIN_POINTS else 1
    CALLS["line_rows_chunks"] += reuse.run_chunks(chunk, n_rows, threads)


@_REGISTRY.kernel
def _general_fix(fix, landing, general, out, lines):
    # line_reuse._general_rows for one slot with the linear rule: the flagged landings by
    # the general rule (general_one_slot_into, point by point), their full costs, np.argmin of
    # each flagged row again and, with lines[0], the codes of those landings
    y, cost, slow = landing
    row, grid, rule = general
    q, best, best_q = out
    with_status, raw, status, low_tol, high_tol = lines
    point = np.empty(1)
    value = np.empty(1)
    count = 0
    n_u = y.shape[1]
    for r in fix:
        for c in range(n_u):
            if slow[r, c]:
                count += 1
                point[0] = y[r, c]
                general_one_slot_into(point, row, grid, rule, value)
                v = value[0]
                q[r, c] = cost[r, c] + v if np.isfinite(v) else np.inf
                if with_status:
                    # the order of slot_line_candidates' tests: below, usable, above
                    vr = raw[r, c]
                    code = 1 if np.isfinite(q[r, c]) else (0 if vr < low_tol else -1)
                    status[r, c] = 2 if vr > high_tol else code
        at, low = 0, q[r, 0]
        for c in range(1, n_u):
            v = q[r, c]
            if low != low:
                break
            if v < low or v != v:
                at, low = c, v
        best[r] = at
        best_q[r] = low
    return count


def general_fix(fix, landing, general, out, lines=None) -> int:
    """The rows :func:`line_rows` flagged, finished by the one-slot general rule; landings done.

    :func:`hevopt.dp.engine.line_reuse._general_rows` for a map of one slot with
    finite lines on a regular grid and the linear rule, in one pass: the same
    numbers bit for bit.

    Parameters
    ----------
    fix : numpy.ndarray of int
        The flagged rows.
    landing : tuple
        ``(y, cost, slow)``, ``(rows, n_u)`` each: the clamped landings, the stage
        cost and the landings left to the general rule.
    general : tuple
        ``(row, grid, rule)`` of :meth:`LineCostToGo._general_rule`.
    out : tuple
        ``(q, best, best_q)`` of :func:`line_rows`, updated on the flagged rows.
    lines : tuple, optional
        ``(raw, status, low - tol, high + tol)``: the codes of the flagged landings too.
    """
    _REGISTRY.compile()
    CALLS["general_fix"] += 1
    if lines is None:
        lines = (False, np.empty((1, 1)), np.empty((1, 1), dtype=np.int8), 0.0, 0.0)
    else:
        lines = (True, lines[0], lines[1], float(lines[2]), float(lines[3]))
    return int(_general_fix(fix, landing, general, out, lines))
