# SPDX-License-Identifier: MIT
"""A run of backward stages over stored landings in one compiled loop (numba).

When every stage of a run reuses a stored evaluation (:mod:`hevopt.dp.engine.reuse`),
a plain or level-set stage is nothing but the pass of
:func:`hevopt.dp.engine._kernels.cached.cached_rows` over its landings with the
next stage's cost-to-go: the loop over the stages of the run is compiled here
too (:mod:`hevopt.dp.engine.runs`), so that a run costs one call instead of
the Python of one stage per stage (about 100 us each, against 20 us of
arithmetic on a 201 x 21 grid). Each stage's rows go through the very body of
``cached_rows`` (``_rows_body``, compiled from the same Python source and
inlined), its minimum becomes the next stage's table as the per-stage path's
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

# the plain Python source of the stage body (its compiled twin may exist already)
_rows_body = getattr(cached._rows_body, "py_func", cached._rows_body)

CALLS: Counter = Counter()

_REGISTRY = KernelRegistry(
    globals(), ["_rows_body"], inline={"_rows_body", "_run_body"}, before=(cached._compiled,)
)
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

    ``values`` and ``level`` flat (``level`` the values again for a plain map),
    the ``sizes`` and element ``strides`` of the table, the level-set ``tol``
    and ``mode`` (0 plain minimum, 1 level set), as in
    :class:`hevopt.dp.kernels.BlockTables`.
    """

    values: np.ndarray
    level: np.ndarray
    sizes: np.ndarray
    strides: np.ndarray
    tol: float
    mode: int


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
def _run_body(landings, tables, out, m):
    # inlined with a constant m, like cached._rows_body (whose body it calls per stage)
    n_stages, n = out.values.shape
    usable = np.zeros(1, dtype=np.bool_)
    codes = np.zeros(1, dtype=np.int8)
    lmin = np.empty(n)
    for s in range(n_stages):
        if s == 0:
            values, level = tables.values, tables.level
        else:
            values = out.values[s - 1]
            level = out.level[s - 1] if tables.mode == 1 else values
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
            False,
            codes,
        )
        row_l = out.level[s] if tables.mode == 1 else lmin
        _rows_body(landing, table, 0, n, (out.best, out.values[s], row_l), m)
        row = out.policy_row[s]
        if row >= 0:
            for r in range(n):
                if np.isfinite(out.values[s, r]):
                    out.policy[row, r] = out.best[r]
                else:
                    out.policy[row, r] = -1


@_kernel
def _run_1(landings, tables, out):
    _run_body(landings, tables, out, 1)


@_kernel
def _run_2(landings, tables, out):
    _run_body(landings, tables, out, 2)


@_kernel
def _run_n(landings, tables, out):
    _run_body(landings, tables, out, landings.frac[0].shape[0])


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
    kernel = _run_1 if m == 1 else _run_2 if m == 2 else _run_n
    kernel(landings, tables, out)
