# SPDX-License-Identifier: MIT
"""Compiled step 1 of the boundary-line search (numba), with the numpy rule as the reference.

:func:`hevopt.dp.engine.lines.line_candidates` classifies every landing of the grid
(below, inside, above the next stage's lines) and finds, per slot and control,
the lowest and highest state whose landing reaches the feasible set, and the
cell where a line is crossed. In numpy that is some forty passes over arrays of
(slots x states x controls); :func:`slot_line_candidates` here is one row-major
pass per slot, with the bands and the usable mask formed inside it, operation
for operation the same (same thresholds, same interpolation of the crossing,
first minimum or maximum as ``argmin`` / ``argmax``, NaN first as they do), so
the two agree bit for bit; ``tests/test_dp_engine_lines.py`` checks it on random
columns. Its crossing rules are shared with the pass that reads the codes of
the grid pass (:mod:`hevopt.dp.engine._kernels.line_pass`). Compiled on first
use and cached on disk like :mod:`hevopt.dp.kernels`, whose
:data:`~hevopt.dp.kernels.AVAILABLE` switch applies. ``CALLS`` counts its calls.

The boundary-line stages also have here :func:`general_one_slot`, the general
landing rule of :func:`hevopt.dp.interp.boundary_line_1d` for one slot (the
landings next to a line), and :func:`cubic_points`; the grid pass of a line
stage is :mod:`hevopt.dp.engine._kernels.line_pass`. Everything goes through the project's
registry (:mod:`hevopt.dp.jit`), the candidate searches with numpy's error
model (0/0 is NaN there, as in the numpy rule).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.jit import KernelRegistry

CALLS: Counter = Counter()

SIDES = ("low", "high")
FIELDS = ("", "_cell", "_target", "_ya", "_yb")

# the helpers are kernels.py's, compiled here from their Python source by the project's
# registry on first use
_locate = getattr(kernels._locate, "py_func", kernels._locate)
_weights = getattr(kernels._weights, "py_func", kernels._weights)
_cubic_1d = getattr(kernels._cubic_1d, "py_func", kernels._cubic_1d)
_line_interior = getattr(kernels._line_interior, "py_func", kernels._line_interior)
# the crossing rules of the candidate searches (here and in line_pass.py), inlined
CROSSING_RULES = (
    "_crossing",
    "_cell_target",
    "_cell_estimate",
    "_start_slot",
    "_keep_crossing",
    "_extreme_point",
)
_REGISTRY = KernelRegistry(
    globals(),
    ["_locate", "_weights", "_cubic_1d", "_line_interior"],
    inline={"_locate", "_line_interior", *CROSSING_RULES},
    before=(kernels._compiled,),
)
compile_kernels = _REGISTRY.compile  # before a module compiling copies of the crossing rules


@_REGISTRY.kernel
def _crossing(sa, sb, side):
    """``(to_low, to_high)``: does the landing cross a line inside the cell?

    ``sa``, ``sb``: the codes of the cell's two nodes (-1 unusable, 0 below,
    1 inside, 2 above the lines). Side 0 (the lowest state): rising through the
    lower line or falling through the upper one; side 1 the reverse.
    """
    if side == 0:
        return sa == 0 and sb >= 1, sa == 2 and sb <= 1
    return sb == 0 and sa >= 1, sb == 2 and sa <= 1


@_REGISTRY.kernel
def _cell_target(sa, sb, lo_a, lo_b, hi_a, hi_b, side):
    # the line a picked cell aims at: the lower one where it crosses it between two nodes
    # of equal bands, else the upper one
    both = sa >= 0 and sb >= 0 and lo_a == lo_b and hi_a == hi_b
    return lo_a if both and _crossing(sa, sb, side)[0] else hi_a


@_REGISTRY.kernel(error_model="numpy")
def _cell_estimate(aim, y_a, y_b, x_a, x_b):
    """Where the landing reaches ``aim`` in the cell ``[x_a, x_b]``, by linear interpolation."""
    fraction = (aim - y_a) / (y_b - y_a)
    if not np.isnan(fraction):
        fraction = min(max(fraction, 0.0), 1.0)
    return x_a + (x_b - x_a) * fraction


@_REGISTRY.kernel
def _start_slot(node_low, node_high, pick, best, nan_seen):
    # every column of a slot: no usable node, no crossing yet
    for j in range(node_low.size):
        node_low[j], node_high[j] = np.inf, -np.inf
        pick[0, j], pick[1, j] = 0, 0
        best[0, j], best[1, j] = np.inf, -np.inf
        nan_seen[0, j], nan_seen[1, j] = False, False


@_REGISTRY.kernel
def _keep_crossing(side, j, cell_index, estimate, pick, best, nan_seen):
    # the extreme crossing of column j so far, as numpy's argmin/argmax over the cells
    # would pick it (they stop at the first NaN)
    if np.isnan(estimate):
        nan_seen[side, j] = True
        pick[side, j], best[side, j] = cell_index, estimate
    elif (side == 0 and estimate < best[0, j]) or (side == 1 and estimate > best[1, j]):
        pick[side, j], best[side, j] = cell_index, estimate


@_REGISTRY.kernel
def _extreme_point(side, si, j, search, out):
    """Write the extreme of column ``j``: the best crossing or the outermost usable node.

    ``search``: ``(node_low, node_high, pick, best, nan_seen)`` of the slot's
    columns; ``out``: the outputs of :func:`candidate_outputs`. Returns the picked
    cell (0 when none crossed), whose landings the caller records.
    """
    node_low, node_high, pick, best, _ = search
    point, cell = out[0], out[1]
    node = node_low[j] if side == 0 else node_high[j]
    b = best[side, j]
    is_cell = b < node if side == 0 else b > node
    at = pick[side, j]
    point[side, si, j] = b if is_cell else node
    cell[side, si, j] = at if is_cell else -1
    return at


@_REGISTRY.kernel(error_model="numpy")
def _slot_columns(grid, landing, lines, out):
    # lines.line_candidates with usable = isfinite(q) and the bands looked up per slot where
    # they are read (band_low = lower[slot] where feasible, NaN elsewhere: no band arrays),
    # traversed row by row (the arrays are C-ordered with the controls last); the same
    # operations per column. landing: (y, q, feasible, slot); lines: (lower, upper, tol);
    # out: candidate_outputs
    y, q, feasible, slot = landing
    lower, upper, tol = lines
    target, ya, yb = out[2], out[3], out[4]
    s, n, n_u = y.shape
    status = np.empty((n, n_u), dtype=np.int8)
    node_low = np.empty(n_u)
    node_high = np.empty(n_u)
    pick = np.empty((2, n_u), dtype=np.int64)
    best = np.empty((2, n_u))
    nan_seen = np.empty((2, n_u), dtype=np.bool_)
    search = (node_low, node_high, pick, best, nan_seen)
    multi = lower.size > 1  # one slot: its lines, without reading the slots
    for si in range(s):
        _start_slot(node_low, node_high, pick, best, nan_seen)
        for i in range(n):
            for j in range(n_u):
                ok = feasible[si, i, j]
                v = y[si, i, j]
                code = -1
                at = 0
                if ok:
                    at = slot[si, i, j] if multi else 0
                    if v < lower[at] - tol:
                        code = 0
                if np.isfinite(q[si, i, j]):
                    code = 1
                if ok and v > upper[at] + tol:
                    code = 2
                status[i, j] = code
                if code == 1:
                    node_low[j] = min(node_low[j], grid[i])
                    node_high[j] = max(node_high[j], grid[i])
        for i in range(n - 1):
            for j in range(n_u):
                sa, sb = status[i, j], status[i + 1, j]
                # equal bands: both nodes feasible (NaN bands never compare equal)
                if sa < 0 or sb < 0 or not (feasible[si, i, j] and feasible[si, i + 1, j]):
                    continue
                at_a = slot[si, i, j] if multi else 0
                at_b = slot[si, i + 1, j] if multi else 0
                lo_a, hi_a = lower[at_a], upper[at_a]
                if not (lo_a == lower[at_b] and hi_a == upper[at_b]):
                    continue
                for side in range(2):
                    to_low, to_high = _crossing(sa, sb, side)
                    if not (to_low or to_high) or nan_seen[side, j]:
                        continue
                    aim = lo_a if to_low else hi_a
                    estimate = _cell_estimate(
                        aim, y[si, i, j], y[si, i + 1, j], grid[i], grid[i + 1]
                    )
                    _keep_crossing(side, j, i, estimate, pick, best, nan_seen)
        for j in range(n_u):
            for side in range(2):
                at = _extreme_point(side, si, j, search, out)
                # the line value and landings at the picked cell (cell 0 when none crossed)
                sa, sb = status[at, j], status[at + 1, j]
                lo_a, lo_b, hi_a, hi_b = np.nan, np.nan, np.nan, np.nan
                if feasible[si, at, j]:
                    at_a = slot[si, at, j] if multi else 0
                    lo_a, hi_a = lower[at_a], upper[at_a]
                if feasible[si, at + 1, j]:
                    at_b = slot[si, at + 1, j] if multi else 0
                    lo_b, hi_b = lower[at_b], upper[at_b]
                target[side, si, j] = _cell_target(sa, sb, lo_a, lo_b, hi_a, hi_b, side)
                ya[side, si, j] = y[si, at, j]
                yb[side, si, j] = y[si, at + 1, j]


def candidate_outputs(shape) -> tuple[np.ndarray, ...]:
    """The five per-side outputs of the candidate passes: ``(2, s, n_controls)`` each."""
    s, _, n_u = shape
    cell = np.empty((2, s, n_u), dtype=np.intp)
    point, target, ya, yb = (np.empty((2, s, n_u)) for _ in range(4))
    return point, cell, target, ya, yb


def candidate_dict(point, cell, target, ya, yb) -> dict[str, np.ndarray]:
    out = {}
    for k, side in enumerate(SIDES):
        for name, array in zip(FIELDS, (point, cell, target, ya, yb), strict=True):
            out[side + name] = array[k]
    return out


def slot_line_candidates(grid, y, q, feasible, slot, lower, upper, tol) -> dict[str, np.ndarray]:
    """Step 1 of the line search from the full costs and the slots, in one row-major pass.

    The bands ``band_low = lower[slot]`` where ``feasible`` (``nan`` elsewhere),
    ``band_high`` likewise, and ``usable = isfinite(q)`` are formed inside the
    pass instead of as arrays; the result is :func:`hevopt.dp.engine.lines.line_candidates`
    on those arrays, bit for bit. Needs ``grid.size >= 2``.

    Parameters
    ----------
    grid : numpy.ndarray
        The continuous grid (``n`` nodes).
    y, q : numpy.ndarray
        Landing state and full cost, ``(s, n, n_controls)``.
    feasible : numpy.ndarray of bool
        Path feasibility, same shape.
    slot : numpy.ndarray of int
        Landing slot, same shape.
    lower, upper : numpy.ndarray
        The next stage's lines per slot (``nan`` for an empty slot).
    tol : float
        Absolute landing tolerance on the lines.
    """
    _REGISTRY.compile()
    CALLS["slot_line_candidates"] += 1
    out = candidate_outputs(y.shape)
    lines = (np.ascontiguousarray(lower, dtype=float), np.ascontiguousarray(upper, dtype=float))
    grid = np.ascontiguousarray(grid, dtype=float)
    _slot_columns(grid, (y, q, feasible, slot), (*lines, float(tol)), out)
    return candidate_dict(*out)


@_REGISTRY.kernel
def general_one_slot_into(y, row, grid, rule, out):
    # interp.boundary_line_1d's one-slot path point by point (its locate is kernels._locate)
    origin, inv_step, lo, hi, vlo, vhi, tol, last_at_or_below, first_at_or_above = rule
    n = grid.size
    index = np.empty(1, dtype=np.int64)
    frac = np.empty(1)
    for p in range(y.size):
        v = y[p]
        if not (v >= lo - tol and v <= hi + tol):
            out[p] = np.inf
            continue
        yc = min(max(v, lo), hi)
        _locate(yc, origin, inv_step, n, index, frac, 0)
        i, t = index[0], frac[0]
        va, vb = row[i], row[i + 1]
        at_lower = i <= last_at_or_below
        at_upper = i + 1 >= first_at_or_above
        if at_lower or at_upper:
            # a cell that touches a line: the partner beyond the line is the line point
            xa = lo if at_lower else grid[i]
            xb = hi if at_upper else grid[i + 1]
            if at_lower:
                va = vlo
            if at_upper:
                vb = vhi
            width = xb - xa
            t = min(max((yc - xa) / width, 0.0), 1.0) if width > 0.0 else 0.0
        result = va + t * (vb - va)
        if not (np.isfinite(va) and np.isfinite(vb)):
            # strict rule: an infinite partner only counts with a positive weight
            if t == 0.0 and np.isfinite(va):
                result = va
            elif t == 1.0 and np.isfinite(vb):
                result = vb
            else:
                result = np.inf
        out[p] = result


def general_one_slot(y, row, grid, rule) -> np.ndarray:
    """:func:`hevopt.dp.interp.boundary_line_1d` for one slot on a regular grid, compiled.

    Parameters
    ----------
    y : numpy.ndarray
        Query points (1-D).
    row : numpy.ndarray
        The slot's values at the grid nodes.
    grid : numpy.ndarray
        The regular grid.
    rule : tuple
        ``(origin, inv_step, lower, upper, value_lower, value_upper, tol,
        last_at_or_below, first_at_or_above)`` as ``boundary_line_1d`` forms them
        (finite lines).
    """
    _REGISTRY.compile()
    CALLS["general_one_slot"] += 1
    out = np.empty(y.shape)
    general_one_slot_into(y, row, grid, rule, out)
    return out


@_REGISTRY.kernel
def _cubic_points(y, slot, linear, values, usable, rule, out):
    # cubic.catmull_rom on one regular axis, point by point: kernels._cubic_1d where the
    # linear value is finite (located by kernels._locate as interp.locate does)
    n, origin, inv_step, multi = rule
    index = np.empty(1, dtype=np.int64)
    frac = np.empty(1)
    w = np.empty((2, 4))
    for p in range(y.size):
        lin = linear[p]
        out[p] = lin
        if not np.isfinite(lin):
            continue
        _locate(y[p], origin, inv_step, n, index, frac, 0)
        base = slot[p] * n if multi else 0
        out[p] = _cubic_1d(values, usable, base, (index[0], frac[0], n, 1), lin, w)


def cubic_points(y, slot, linear, values, usable, rule) -> np.ndarray:
    """:func:`hevopt.dp.engine.costtogo.cubic.catmull_rom` on one regular axis at a few points.

    Parameters
    ----------
    y, slot, linear : numpy.ndarray
        Points, their slots (int64) and the linear value there, 1-D of one size.
    values, usable : numpy.ndarray
        The flat table and the nodes the cubic may use (finite and valid).
    rule : tuple
        ``(n, origin, inv_step, multi)``: grid size (at least 3), first node,
        inverse step and whether the table has several slots.
    """
    _REGISTRY.compile()
    CALLS["cubic_points"] += 1
    out = np.empty(y.shape)
    _cubic_points(y, slot, linear, values, usable, rule, out)
    return out
