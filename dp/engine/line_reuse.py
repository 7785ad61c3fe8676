# SPDX-License-Identifier: MIT
"""Boundary-line stages: the grid minimum in one compiled pass over a block's evaluation.

A boundary-line stage (``boundary="line"``) evaluates the model on each block,
or, with ``DPOptions.reuse_evaluations``, reads the checked model outputs stored
by an earlier stage with the same inputs (:mod:`hevopt.dp.engine.reuse`). Either way
its Bellman minimum at the grid nodes is one compiled pass per block
(:func:`hevopt.dp.engine._kernels.line_pass.line_rows`) instead of the landing rule, the
cubic and the minimum in numpy: the landings strictly between the two lines of
the next stage and away from infinite nodes (the "fast" ones of
:meth:`hevopt.dp.engine.costtogo.line.LineCostToGo._landing_regular`) are interpolated
there, the cubic of :func:`hevopt.dp.engine.costtogo.cubic.catmull_rom` on top when
``DPOptions.interpolation="cubic"``, the stage cost added and the first minimum
kept. The landings next to a line or an infinite node (a few per row at most)
take the general rule of :func:`hevopt.dp.interp.boundary_line_1d` in numpy, and
the rows that hold one take numpy's minimum again. Every operation is the numpy
path's, so the cost-to-go, policy and lines are the same bit for bit
(``tests/test_dp_engine_lines.py``).

With the compiled line search, the same pass classifies every landing for step 1
of the search (:func:`hevopt.dp.engine._kernels.line_pass.status_line_candidates` then reads
one byte per landing instead of the landings, their costs and feasibility: one
pass over the stored evaluation per stage), and it runs on row chunks in
``DPOptions.kernel_threads`` threads on large blocks.

A one-state landing is located in the pass itself (two floating-point
operations: storing its cell and fraction would cost more memory traffic than it
saves). The pass applies where :meth:`LineCostToGo.kernel_arguments` does (one
regular grid, every slot with the same finite lines).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.engine._kernels import line_pass
from hevopt.dp.engine.costtogo import LineCostToGo
from hevopt.dp.engine.costtogo.cubic import stencil_codes
from hevopt.dp.engine.evaluation import read_only

# landings finished by the general rule (tests check that both branches ran)
LANDINGS: Counter = Counter()


def line_tables(ctg, cubic: bool):
    """``(table, rule)`` of the compiled ``line_pass.line_rows`` for a map, or None.

    None when numba is missing or disabled, the map is not a
    :class:`LineCostToGo` or its regular rule does not apply. Computed once per
    map and rule (every block of a stage asks).
    """
    if not kernels.AVAILABLE or type(ctg) is not LineCostToGo:
        return None
    key = "_line_rows_cubic" if cubic else "_line_rows_linear"
    if key not in ctg.__dict__:
        tables = None
        arguments = ctg.kernel_arguments()
        if arguments is not None:
            values, n, origin, inv_step, lower, upper, tol, first_in, last_in = arguments
            smooth = bool(cubic and n >= 3)  # catmull_rom keeps the linear value below 3 nodes
            usable = usable4 = np.zeros(1, dtype=bool)
            if smooth:
                nodes = ctg.usable_nodes()  # (slots, n): finite and between the lines
                usable = nodes.reshape(-1)
                # the cells whose four-node stencil applies (the cubic's rule, once per map)
                usable4 = (stencil_codes(nodes) == 0).reshape(-1)
            table = (np.ascontiguousarray(values, dtype=float), usable, usable4)
            rule = (int(n), origin, inv_step, lower, upper, tol, first_in, last_in, smooth)
            tables = (table, rule)
        ctg.__dict__[key] = tables
    return ctg.__dict__[key]


def line_minimum(ev, next_ctg: LineCostToGo, tables, threads: int = 1, search=None):
    """Bellman minimum of one block on a boundary-line map: ``(argmin, minimum, q, found)``.

    The numbers of :func:`hevopt.dp.engine.stage._plain_minimum` with the map's
    landing rule (and its cubic), bit for bit. With ``search``, the same pass
    also classifies every landing for step 1 of the line search (one byte per
    landing), and ``found`` is
    :func:`hevopt.dp.engine._kernels.lines.slot_line_candidates` of the block read from
    those codes (:func:`~hevopt.dp.engine._kernels.line_pass.status_line_candidates`): the
    stored landings are read once per stage.

    Parameters
    ----------
    ev : StageEval
        The block's model outputs (stored or fresh), whole slots.
    next_ctg : LineCostToGo
        Cost-to-go of the next stage.
    tables : tuple
        :func:`line_tables` of ``next_ctg``.
    threads : int
        Threads of the compiled pass, on row chunks (rows are independent); one
        below :data:`~hevopt.dp.engine._kernels.line_pass.THREADED_MIN_POINTS` pairs.
    search : tuple, optional
        ``(grid, tol)``: the continuous grid (two nodes or more) and the landing
        tolerance of the line search.

    Returns
    -------
    best : numpy.ndarray of int
        First minimising control of each row.
    best_q : numpy.ndarray
        The minimum (``+inf`` where no control is feasible).
    q : numpy.ndarray
        Full costs ``(rows, n_u)``, ``+inf`` where infeasible.
    found : dict or None
        The line candidates of the block (None without ``search``).
    """
    shape = ev.shape
    rows, n_u = shape
    y = ev.next_cont[0]
    slot = read_only(np.asarray(ev.next_slot, dtype=np.int64), shape)
    cost = read_only(ev.cost, shape)
    feasible = read_only(ev.feasible, shape)
    q = np.empty(shape)
    slow = np.zeros(shape, dtype=bool)
    row_slow = np.zeros(rows, dtype=bool)
    best = np.zeros(rows, dtype=np.int64)
    best_q = np.empty(rows)
    table, rule = tables
    out = (q, slow, row_slow, best, best_q)
    lines = status = raw = None
    low, high, tol = rule[3], rule[4], rule[5]  # the lines common to the slots
    if search is not None and float(search[1]) != tol:
        search = None  # the search's tolerance is not the map's: slot_line_candidates
    if search is not None:
        grid = search[0]
        raw = read_only(ev.next_raw[0], shape)
        status = np.empty(shape, dtype=np.int8)
        lines = (raw, status, float(grid[0]), float(grid[-1]))
    line_pass.line_rows((y, slot, feasible, cost), table, rule, 0, rows, out, threads, lines)
    fix = np.flatnonzero(row_slow)
    if fix.size:
        _general_rows(
            next_ctg, rule, fix, y=y, slot=slot, cost=cost, out=out, status=status, raw=raw
        )
    found = None
    if search is not None:
        found = line_pass.status_line_candidates(grid, raw, status, feasible, (low, high))
    return best, best_q, q, found


def _general_rows(next_ctg, rule, fix, *, y, slot, cost, out, status, raw) -> None:
    """The rows the compiled pass flagged: their landings by the general rule.

    In one compiled pass for a map of one slot with the linear rule
    (:func:`hevopt.dp.engine._kernels.line_pass.general_fix`), in numpy otherwise.
    """
    q, slow, _, best, best_q = out
    compiled = next_ctg.compiled and line_pass.ENABLED and not rule[-1]
    general = next_ctg.general_rule() if compiled else None
    if general is not None:
        low, high, tol = rule[3], rule[4], rule[5]
        lines = None if status is None else (raw, status, low - tol, high + tol)
        done = line_pass.general_fix(fix, (y, cost, slow), general, (q, best, best_q), lines)
        LANDINGS["general"] += done
        return
    # row-major order, as np.nonzero(slow) (searched on the flagged rows only)
    sub_r, c_idx = np.nonzero(slow[fix])
    r_idx = fix[sub_r]
    LANDINGS["general"] += r_idx.size
    # the general rule where the interior one does not apply, as _landing_regular does
    ys, slots = y[r_idx, c_idx], slot[r_idx, c_idx]
    value = next_ctg.general_landing(ys, slots)
    if rule[-1]:
        value = next_ctg.cubic_on(ys, slots, value)
    with np.errstate(invalid="ignore"):
        q[r_idx, c_idx] = np.where(np.isfinite(value), cost[r_idx, c_idx] + value, np.inf)
    b = np.argmin(q[fix], axis=1)
    best[fix] = b
    best_q[fix] = q[fix, b]
    if status is not None:
        # their codes, now that their cost is known (path-feasible landings: the
        # order of slot_line_candidates' tests, below, usable, above)
        low, high, tol = rule[3], rule[4], rule[5]
        v = raw[r_idx, c_idx]
        code = np.where(np.isfinite(q[r_idx, c_idx]), 1, np.where(v < low - tol, 0, -1))
        status[r_idx, c_idx] = np.where(v > high + tol, 2, code)
