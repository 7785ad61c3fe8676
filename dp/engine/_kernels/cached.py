# SPDX-License-Identifier: MIT
"""Compiled Bellman minimum over stored landings (numba), for reused stage evaluations.

When consecutive stages share one model evaluation (``DPOptions.reuse_evaluations``,
:mod:`hevopt.dp.engine.reuse`), the landings of every (state, control) pair are located
on the grids once (:func:`locate_rows`: the flat table index of the cell's first
corner and the fraction along each axis) and every stage only gathers the next
cost-to-go there (:func:`cached_rows`). The rules are those of
:func:`hevopt.dp.kernels.bellman_rows` operation for operation (its helpers
``_locate``, ``_cubic_1d``, ``_cubic_2d`` and the strict corner sum ``_corner_sum``
are compiled here from the same Python source),
so both give the same numbers bit for bit; ``tests/test_dp_engine_reuse.py``
checks it. One and two continuous states have unrolled corner sums (the
benchmark's cases); more run the general loop. The cubic reads the stencil of a
landing's cell from a table of codes made once per map
(:func:`hevopt.dp.engine.costtogo.cubic.stencil_codes`, the last element of the kernel tables)
instead of testing the stencil's nodes at every landing and searching the
choices: the value those tests would reach, at 1.7 times the speed on the
two-state benchmark.

Compiled on first use and cached on disk like :mod:`hevopt.dp.kernels`, whose
:data:`~hevopt.dp.kernels.AVAILABLE` switch applies. The kernels release the
GIL: :func:`cached_rows` runs on row chunks in ``DPOptions.kernel_threads``
threads. ``CALLS`` counts the calls of each kernel (tests check that it ran).
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from hevopt.dp import kernels
from hevopt.dp.jit import KernelRegistry

# the plain Python sources of the shared helpers (their compiled twins may exist already)
_locate = getattr(kernels._locate, "py_func", kernels._locate)
_cubic_1d = getattr(kernels._cubic_1d, "py_func", kernels._cubic_1d)
_cubic_2d = getattr(kernels._cubic_2d, "py_func", kernels._cubic_2d)
_weights = getattr(kernels._weights, "py_func", kernels._weights)
_catmull_rom_sum = getattr(kernels._catmull_rom_sum, "py_func", kernels._catmull_rom_sum)
_corner_sum = getattr(kernels._corner_sum, "py_func", kernels._corner_sum)

# inlined into their callers (numba IR): the number of axes becomes a constant, and no
# array arguments are passed per landing (a call per landing made the pass 5x slower)
_INLINE = {
    "_rows_body",
    "_landing_body",
    "_linear_body",
    "_locate_body",
    "_locate",
    "_catmull_rom_sum",
    "_strict_at",
    "_cubic_2d",
    "_catmull_rom_4x4_sum",
    "_split_corner",
    "_corner_sum",
}
CALLS: Counter = Counter()


_REGISTRY = KernelRegistry(
    globals(),
    ["_weights", "_locate", "_cubic_1d", "_cubic_2d", "_catmull_rom_sum", "_corner_sum"],
    inline=_INLINE,
    before=(kernels._compiled,),
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile  # compiles every kernel of this module on first use


@_kernel
def _locate_body(block, grids, flat, frac, m):
    # flat[r, j]: table index of the cell's first corner (-1: infeasible); frac[axis, r, j];
    # inlined with a constant m like _rows_body
    nxt, slot, feasible = block
    origin, inv_step, sizes, strides = grids
    rows, n_u = flat.shape
    index = np.empty(m, dtype=np.int64)
    f = np.empty(m)
    for r in range(rows):
        for j in range(n_u):
            if not feasible[r, j]:
                flat[r, j] = -1
                continue
            base = slot[r, j] * strides[0]  # 0 for one slot
            for axis in range(m):
                _locate(nxt[axis, r, j], origin[axis], inv_step[axis], sizes[axis], index, f, axis)
                base += index[axis] * strides[axis + 1]
                frac[axis, r, j] = f[axis]
            flat[r, j] = base


@_kernel
def _locate_rows_1(block, grids, flat, frac):
    _locate_body(block, grids, flat, frac, 1)


@_kernel
def _locate_rows_2(block, grids, flat, frac):
    _locate_body(block, grids, flat, frac, 2)


@_kernel
def _locate_rows_n(block, grids, flat, frac):
    _locate_body(block, grids, flat, frac, block[0].shape[0])


@_kernel
def _strict_at(table, flat, frac, r, j, strides, m):
    # kernels._strict from a stored first corner (corner order, weights and sums the same;
    # one and two axes unrolled, more by kernels._corner_sum)
    if m == 1:
        f0 = frac[0, r, j]
        v0 = table[flat]
        v1 = table[flat + strides[1]]
        w0 = 1.0 - f0
        total = 0.0
        if v0 == np.inf:
            if w0 > 0.0:
                return np.inf
        else:
            total = v0 * w0
        if v1 == np.inf:
            if f0 > 0.0:
                return np.inf
        else:
            total += v1 * f0
        return total
    if m == 2:
        f0 = frac[0, r, j]
        f1 = frac[1, r, j]
        g0 = 1.0 - f0
        g1 = 1.0 - f1
        s1 = strides[1]
        s2 = strides[2]
        total = 0.0
        v = table[flat]
        w = g0 * g1
        if v == np.inf:
            if w > 0.0:
                return np.inf
        else:
            total = v * w
        v = table[flat + s2]
        w = g0 * f1
        if v == np.inf:
            if w > 0.0:
                return np.inf
        else:
            total += v * w
        v = table[flat + s1]
        w = f0 * g1
        if v == np.inf:
            if w > 0.0:
                return np.inf
        else:
            total += v * w
        v = table[flat + s1 + s2]
        w = f0 * f1
        if v == np.inf:
            if w > 0.0:
                return np.inf
        else:
            total += v * w
        return total
    return _corner_sum(table, flat, frac[:, r, j], strides, m)


@_kernel
def _catmull_rom_4x4_sum(values, base, i0, i1, s1, t0, t1):
    # kernels._weights(t, 0) for both axes, then the 16 nodes in _cubic_2d's order (the
    # caller looked their usability up: cubic.stencil_codes)
    t2, u2 = t0 * t0, t1 * t1
    t3, u3 = t2 * t0, u2 * t1
    a0 = 0.5 * (-t3 + 2.0 * t2 - t0)
    a1 = 0.5 * (3.0 * t3 - 5.0 * t2 + 2.0)
    a2 = 0.5 * (-3.0 * t3 + 4.0 * t2 + t0)
    a3 = 0.5 * (t3 - t2)
    b0 = 0.5 * (-u3 + 2.0 * u2 - t1)
    b1 = 0.5 * (3.0 * u3 - 5.0 * u2 + 2.0)
    b2 = 0.5 * (-3.0 * u3 + 4.0 * u2 + t1)
    b3 = 0.5 * (u3 - u2)
    total = 0.0
    for a in range(4):
        wa = a0 if a == 0 else (a1 if a == 1 else (a2 if a == 2 else a3))
        node = base + (i0 - 1 + a) * s1 + i1 - 1
        total += (wa * b0) * values[node]
        total += (wa * b1) * values[node + 1]
        total += (wa * b2) * values[node + 2]
        total += (wa * b3) * values[node + 3]
    return total


@_kernel
def _split_corner(corner, strides, multi_slot):
    # a stored first corner as (start of its slot's table, index within it)
    if not multi_slot:
        return 0, corner
    base = (corner // strides[0]) * strides[0]
    return base, corner - base


@_kernel
def _coded_stencil(values, corner, t0, t1, strides, code, w, m):
    # the cubic of stencil ``code`` at one landing (fractions t0, t1 in its cell; t1 unused
    # for one axis), in _cubic_1d's and _cubic_2d's order
    if m == 1:  # the last axis has stride 1: the nodes follow the corner
        f0, k0 = _weights(t0, code, w[0])
        total = 0.0
        for a in range(k0):
            total += w[0, a] * values[corner + f0 + a]
        return total
    base, rest = _split_corner(corner, strides, values.size > strides[0])
    s1 = strides[1]
    i0 = rest // s1
    i1 = rest - i0 * s1
    f0, k0 = _weights(t0, code // 3, w[0])
    f1, k1 = _weights(t1, code % 3, w[1])
    total = 0.0
    for a in range(k0):
        row = base + (i0 + f0 + a) * s1 + i1 + f1
        for b in range(k1):
            total += (w[0, a] * w[1, b]) * values[row + b]
    return total


@_kernel
def _rows_body(landing, table, first, last, out, m):
    # rows first..last-1 of kernels._bellman_rows on stored landings, into best/best_q/lmin;
    # inlined with a constant m (a run-time m makes the pass ten times slower)
    flat, frac, cost = landing
    values, level, usable, sizes, strides, tol, mode, cubic, codes = table
    n_codes = 3 if m == 1 else 9  # cubic.stencil_codes: 3**m is 'no stencil'
    best, best_q, lmin = out
    n_u = flat.shape[1]
    w = np.empty((max(m, 2), 4))
    lv_row = np.empty(n_u)
    multi_slot = values.size > strides[0]
    for r in range(first, last):
        row_best, row_q, row_l = 0, np.inf, np.inf
        for j in range(n_u):
            lv_row[j] = np.inf
            corner = flat[r, j]
            if corner < 0:
                continue
            if mode == 1:
                lv = _strict_at(level, corner, frac, r, j, strides, m)
                lv_row[j] = lv
                if lv < row_l:
                    row_l = lv
                if lv > tol:
                    continue
            code = codes[corner] if cubic else n_codes
            if code < n_codes:
                # the cell's stencil, settled per table (cubic.stencil_codes): its nodes are
                # usable, so finite, so the strict value is finite and this is the value the
                # search over the choices below would return
                if code == 0 and m == 1:
                    # the slot's base is a multiple of the stride 1 of the last axis
                    smooth = _catmull_rom_sum(values, corner - 1, frac[0, r, j])
                elif code == 0 and m == 2:
                    base, rest = _split_corner(corner, strides, multi_slot)
                    i0 = rest // strides[1]
                    smooth = _catmull_rom_4x4_sum(
                        values,
                        base,
                        i0,
                        rest - i0 * strides[1],
                        strides[1],
                        frac[0, r, j],
                        frac[1, r, j],
                    )
                else:
                    t1 = frac[1, r, j] if m > 1 else 0.0
                    smooth = _coded_stencil(values, corner, frac[0, r, j], t1, strides, code, w, m)
                if np.isfinite(smooth):
                    q = cost[r, j] + smooth
                    if q < row_q:
                        row_q = q
                        row_best = j
                    continue
            raw = _strict_at(values, corner, frac, r, j, strides, m)
            if raw == np.inf:
                continue
            if cubic and code < n_codes:
                # a stencil sum overflowed: kernels._bellman_rows' search over the choices,
                # the cell recovered from the stored first corner (last axis stride 1)
                base, rest = _split_corner(corner, strides, multi_slot)
                t0 = frac[0, r, j]
                if m == 1:
                    raw = _cubic_1d(values, usable, base, (rest, t0, sizes[0], 1), raw, w)
                else:
                    i0 = rest // strides[1]
                    axis0 = (i0, t0, sizes[0], strides[1])
                    axis1 = (rest - i0 * strides[1], frac[1, r, j], sizes[1], 1)
                    raw = _cubic_2d(values, usable, base, axis0, axis1, raw, w)
            q = cost[r, j] + raw
            if q < row_q:
                row_q = q
                row_best = j
        if mode == 1 and row_q == np.inf:
            fallback, fallback_q = 0, np.inf
            for j in range(n_u):
                if not lv_row[j] <= row_l + 1e-9 or lv_row[j] == np.inf:
                    continue
                q = cost[r, j] + _strict_at(values, flat[r, j], frac, r, j, strides, m)
                if q < fallback_q:
                    fallback_q = q
                    fallback = j
            row_best, row_q = fallback, fallback_q
        best[r] = row_best
        best_q[r] = row_q
        lmin[r] = row_l


@_kernel
def _cached_rows_1(landing, table, first, last, out):
    _rows_body(landing, table, first, last, out, 1)


@_kernel
def _cached_rows_2(landing, table, first, last, out):
    _rows_body(landing, table, first, last, out, 2)


@_kernel
def _cached_rows_n(landing, table, first, last, out):
    _rows_body(landing, table, first, last, out, landing[1].shape[0])


@_kernel
def _linear_body(landing, table, first, last, out, m):
    # _rows_body with the cubic off as a constant of the compiled loop: its branches fold
    # away (a fifth of the two-state pass), the operations left are the same
    values, level, usable, sizes, strides, tol, mode, _cubic, codes = table
    table = (values, level, usable, sizes, strides, tol, mode, False, codes)
    _rows_body(landing, table, first, last, out, m)


@_kernel
def _linear_rows_1(landing, table, first, last, out):
    _linear_body(landing, table, first, last, out, 1)


@_kernel
def _linear_rows_2(landing, table, first, last, out):
    _linear_body(landing, table, first, last, out, 2)


@_kernel
def _linear_rows_n(landing, table, first, last, out):
    _linear_body(landing, table, first, last, out, landing[1].shape[0])


@_kernel
def _landing_body(block, table, out, m):
    # the landing rule of a plain or level-set map at the feasible pairs of a block (the
    # strict corner sum of _rows_body; +inf at the others, whose landing is never read)
    values, level, origin, inv_step, sizes, strides, tol, mode = table
    rows, n_u = out.shape
    flat = np.empty((rows, n_u), dtype=np.int64)
    frac = np.empty((m, rows, n_u))
    _locate_body(block, (origin, inv_step, sizes, strides), flat, frac, m)
    for r in range(rows):
        for j in range(n_u):
            corner = flat[r, j]
            out[r, j] = np.inf
            if corner < 0:
                continue
            if mode == 1 and not _strict_at(level, corner, frac, r, j, strides, m) <= tol:
                continue
            out[r, j] = _strict_at(values, corner, frac, r, j, strides, m)


@_kernel
def _landing_rows_1(block, table, out):
    _landing_body(block, table, out, 1)


@_kernel
def _landing_rows_2(block, table, out):
    _landing_body(block, table, out, 2)


@_kernel
def _landing_rows_n(block, table, out):
    _landing_body(block, table, out, block[0].shape[0])


def landing_rows(nxt, slot, feasible, tables, out) -> None:
    """The cost-to-go of a plain or level-set map at a block's landings, into ``out``.

    The values of its ``landing`` (the strict multilinear rule; ``+inf`` outside
    the level set) at every feasible pair, ``+inf`` at the others: the forward
    steps' landing (:func:`hevopt.dp.engine.stage.forward_landing`) in one call.

    Parameters
    ----------
    nxt, slot, feasible, tables
        As in :func:`locate_rows`.
    out : numpy.ndarray
        Output ``(rows, n_u)``.
    """
    _compiled()
    CALLS["landing_rows"] += 1
    m = nxt.shape[0]
    kernel = _landing_rows_1 if m == 1 else _landing_rows_2 if m == 2 else _landing_rows_n
    t = tables
    table = (t.values, t.level, t.origin, t.inv_step, t.sizes, t.strides, float(t.tol), t.mode)
    kernel((nxt, slot, feasible), table, out)


def locate_rows(nxt, slot, feasible, tables, flat, frac) -> None:
    """Locate the landings of a block on regular grids, into ``flat`` and ``frac``.

    Parameters
    ----------
    nxt : numpy.ndarray
        Landings ``(m, rows, n_u)``, clamped into the grids.
    slot : numpy.ndarray of int
        Slot of each landing ``(rows, n_u)``.
    feasible : numpy.ndarray of bool
        ``(rows, n_u)``.
    tables : hevopt.dp.kernels.BlockTables
        The grids of the next cost-to-go (``origin``, ``inv_step``, ``sizes``,
        ``strides``).
    flat : numpy.ndarray of int32
        Output ``(rows, n_u)``: flat index of the first corner of the landing's
        cell in the table ``(slot, i_1, ..., i_m)``; -1 where infeasible.
    frac : numpy.ndarray
        Output ``(m, rows, n_u)``: position in the cell along each axis.
    """
    _compiled()
    CALLS["locate_rows"] += 1
    m = nxt.shape[0]
    kernel = _locate_rows_1 if m == 1 else _locate_rows_2 if m == 2 else _locate_rows_n
    grids = (tables.origin, tables.inv_step, tables.sizes, tables.strides)
    kernel((nxt, slot, feasible), grids, flat, frac)


def cached_rows(landing, tables, first, last, out) -> None:
    """Bellman minimum of the rows from ``first`` to ``last`` (excluded) on stored landings.

    Parameters
    ----------
    landing : tuple of numpy.ndarray
        ``(flat, frac, cost)``: ``flat`` and ``frac`` from :func:`locate_rows`, the
        stage cost ``(rows, n_u)``.
    tables : hevopt.dp.kernels.BlockTables
        :func:`hevopt.dp.engine.stage._kernel_tables` of the next cost-to-go.
    first, last : int
        Row range.
    out : tuple of numpy.ndarray
        ``(best, best_q, lmin)``, outputs of length ``rows``: argmin, minimum,
        level minimum (``mode == 1``).
    """
    _compiled()
    CALLS["cached_rows"] += 1
    values, level, usable, _origin, _inv, sizes, strides, tol, mode, cubic, codes = tables
    m = landing[1].shape[0]
    if cubic:
        kernel = _cached_rows_1 if m == 1 else _cached_rows_2 if m == 2 else _cached_rows_n
    else:
        kernel = _linear_rows_1 if m == 1 else _linear_rows_2 if m == 2 else _linear_rows_n
    table = (values, level, usable, sizes, strides, float(tol), int(mode), bool(cubic), codes)
    kernel(landing, table, first, last, out)
