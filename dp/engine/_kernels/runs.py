# SPDX-License-Identifier: MIT
"""A run of backward stages over stored landings in one compiled loop (numba).

When every stage of a run reuses a stored evaluation (:mod:`hevopt.dp.engine.reuse`),
a plain or level-set stage is nothing but the pass of
:func:`hevopt.dp.engine._kernels.cached.cached_rows` over its landings with the
next stage's cost-to-go: the loop over the stages of the run is compiled here
too (:mod:`hevopt.dp.engine.runs`), so that a run costs one call instead of
the Python of one stage per stage (about 100 us each, against 20 us of
arithmetic on a 201 x 21 grid). Each stage's rows go through the very kernel
of ``cached_rows`` (called, not inlined: one compilation serves both paths,
about ten seconds less of a fresh environment's compile per run kernel), its
minimum becomes the next stage's table as the per-stage path's
map would give it (``values`` the minimum, ``level`` the level minimum), so
the cost-to-go, level set and policy are the same bit for bit
(``tests/test_dp_engine_runs.py``).

Compiled on first use and cached on disk like the other kernels; ``CALLS``
counts the calls (tests check that the run took this path).
"""

from __future__ import annotations

from collections import Counter
from typing import NamedTuple

import numpy as np

from hevopt.dp.engine._kernels import cached
from hevopt.dp.jit import KernelRegistry

CALLS: Counter = Counter()

_INLINE = {"_run_body", "_box_usable"}
_REGISTRY = KernelRegistry(globals(), inline=_INLINE, before=(cached._compiled,))
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile


class RunLandings(NamedTuple):
    """The stored landings of a run: one entry per distinct stage input.

    ``flat``, ``frac`` and ``cost`` are typed lists of the entries'
    :class:`hevopt.dp.engine.reuse.LocatedStage` arrays; ``entry[s]`` is the
    entry of the run's ``s``-th stage (stages from the last one down).
    """

    flat: object
    frac: object
    cost: object
    entry: np.ndarray


class RunTables(NamedTuple):
    """The cost-to-go after the run's last stage and the layout every stage shares.

    As in :class:`hevopt.dp.kernels.BlockTables`: ``values`` and ``level`` flat
    (``level`` the values again for a plain map), the nodes the cubic may use
    (``usable``) and its stencil codes (``codes``), the ``sizes`` and element
    ``strides`` of the table, the level-set ``tol``, ``mode`` (0 plain minimum, 1
    level set) and ``cubic``; ``spans`` the (first node, node count) of each
    stencil choice (:func:`hevopt.dp.engine.costtogo.cubic.stencil_codes`).
    """

    values: np.ndarray
    level: np.ndarray
    usable: np.ndarray
    codes: np.ndarray
    sizes: np.ndarray
    strides: np.ndarray
    tol: float
    mode: int
    cubic: bool
    spans: np.ndarray


class RunOutput(NamedTuple):
    """Per stage of the run (stages from the last one down): what its map holds.

    ``values[s]`` the minimum, ``level[s]`` the level minimum (``mode`` 1; one
    row otherwise), ``policy[policy_row[s]]`` the first minimising control, -1
    where none is finite (not written where ``policy_row[s] < 0``); ``best`` is
    scratch of one row.
    """

    values: np.ndarray
    level: np.ndarray
    policy: np.ndarray
    policy_row: np.ndarray
    best: np.ndarray


@_kernel
def _box_usable(usable, base, start, length, sizes, s1, m):
    # whether every node of a stencil box lies in the grid and is usable (start[a], length[a]
    # along each axis from the slot's first node ``base``)
    for a in range(length[0]):
        i = start[0] + a
        if i < 0 or i >= sizes[0]:
            return False
        if m == 1:
            if not usable[base + i]:
                return False
            continue
        for b in range(length[1]):
            j = start[1] + b
            if j < 0 or j >= sizes[1] or not usable[base + i * s1 + j]:
                return False
    return True


@_kernel
def _stencil_codes(usable, sizes, strides, spans, codes, m):
    # cubic.stencil_codes of one table of one or two axes: the first choice in
    # catmull_rom's order (c_1 slowest) whose box of nodes is usable, 3**m where none is
    none = 3**m
    s1 = strides[1] if m == 2 else 1
    rows = sizes[1] if m == 2 else 1
    start = np.zeros(2, dtype=np.int64)
    length = np.ones(2, dtype=np.int64)
    for base in range(0, usable.size, strides[0]):
        for i in range(sizes[0]):
            for j in range(rows):
                code = none
                for choice in range(none):
                    c0 = choice // 3 if m == 2 else choice
                    start[0], length[0] = i + spans[c0, 0], spans[c0, 1]
                    if m == 2:
                        c1 = choice - 3 * c0
                        start[1], length[1] = j + spans[c1, 0], spans[c1, 1]
                    if _box_usable(usable, base, start, length, sizes, s1, m):
                        code = choice
                        break
                codes[base + i * s1 + j] = code


@_kernel
def _run_body(landings, tables, out, m, rows):
    # inlined with a constant m; ``rows`` is the per-stage path's compiled kernel of cached
    # (its very code and signature: one compilation serves both paths, and a call per
    # stage costs nothing beside the stage's rows)
    n_stages, n = out.values.shape
    usable, codes = tables.usable.copy(), tables.codes.copy()
    lmin = np.empty(n)
    first_row = np.int64(0)
    for s in range(n_stages):
        if s == 0:
            values, level = tables.values, tables.level
        else:
            values = out.values[s - 1]
            level = out.level[s - 1] if tables.mode == 1 else values
            if tables.cubic:
                # the next map's nodes for the cubic, as stage._kernel_tables makes them
                for r in range(n):
                    usable[r] = np.isfinite(values[r]) and (
                        tables.mode == 0 or level[r] <= tables.tol
                    )
                _stencil_codes(usable, tables.sizes, tables.strides, tables.spans, codes, m)
        e = landings.entry[s]
        landing = (landings.flat[e], landings.frac[e], landings.cost[e])
        table = (
            values,
            level,
            usable,
            tables.sizes,
            tables.strides,
            tables.tol,
            tables.mode,
            tables.cubic,
            codes,
        )
        row_l = out.level[s] if tables.mode == 1 else lmin
        # rows 0..n-1 with a typed (not literal) first row: the per-stage path's signature
        rows(landing, table, first_row, n, (out.best, out.values[s], row_l))
        row = out.policy_row[s]
        if row >= 0:
            for r in range(n):
                if np.isfinite(out.values[s, r]):
                    out.policy[row, r] = out.best[r]
                else:
                    out.policy[row, r] = -1


@_kernel
def _linear_run_1(landings, tables, out):
    _run_body(landings, tables, out, 1, cached._linear_rows_1)


@_kernel
def _linear_run_2(landings, tables, out):
    _run_body(landings, tables, out, 2, cached._linear_rows_2)


@_kernel
def _linear_run_n(landings, tables, out):
    _run_body(landings, tables, out, landings.frac[0].shape[0], cached._linear_rows_n)


@_kernel
def _run_1(landings, tables, out):
    _run_body(landings, tables, out, 1, cached._cached_rows_1)


@_kernel
def _run_2(landings, tables, out):
    _run_body(landings, tables, out, 2, cached._cached_rows_2)


def run_stages(landings: RunLandings, tables: RunTables, out: RunOutput) -> None:
    """Every stage of a run, from the last one down, into ``out``.

    Parameters
    ----------
    landings : RunLandings
    tables : RunTables
    out : RunOutput
        Filled in place.
    """
    _compiled()
    CALLS["run_stages"] += 1
    m = landings.frac[0].shape[0]
    if tables.cubic:
        kernel = _run_1 if m == 1 else _run_2  # the cubic kernel: one and two axes
    else:
        kernel = _linear_run_1 if m == 1 else _linear_run_2 if m == 2 else _linear_run_n
    kernel(landings, tables, out)
