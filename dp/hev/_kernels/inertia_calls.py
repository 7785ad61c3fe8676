# SPDX-License-Identifier: MIT
"""The inertia DP's Bellman minimum over every previous ratio in one compiled pass.

:func:`previous_ratio_minimum` does for each previous-ratio node ``r`` what
:meth:`hevopt.dp.hev.inertia.InertiaRecursion._minimise_rows` does in three passes
(the costs of every (node, candidate) pair of
:func:`hevopt.dp.hev._kernels.costs.node_costs`, the group minimum of
:func:`hevopt.dp.tabled._kernels.group_minimum`, then the separable penalty pass for
the slots ``(e, r)``), without storing the ``nodes x candidates`` block: a candidate's
total ``((fuel + landing) + ratio factor) + event factor`` is formed in the
association of those passes, and the incumbent of each slot is replaced by the key
``(total, engine state, fuel + landing + ratio factor, ratio node, fuel + landing,
candidate)`` in lexicographic order, which is the choice of the three passes (ties
included), because adding a constant is monotone in floating point; so the order in
which candidates are evaluated does not change the choice, and a candidate may be
skipped wherever a lower bound of its total exceeds both incumbents (strictly: a tie
must be evaluated). Two bounds do that, both only where every landing they cover is
one the interior rule takes: :func:`~hevopt.dp.hev._kernels.inertia.block_floor` (a
block's least fuel plus the least node its landings can meet) for a group of
candidates (one next slot) or a block of it, by ascending battery power; and the
member bound ``fuel + kappa P + offset`` of
:mod:`hevopt.dp.hev._kernels.inertia_floor` (tangents of the next map's lower hull and
of the convex current, one per next row and node, shared by every previous ratio), for
a whole group (the least over its members, from their lower-left (power, fuel) chain:
:func:`~hevopt.dp.hev._kernels.inertia_floor.hull_floor`), for a block (its least fuel
and least power) and for each control, two operations each. Both are strict (a tie
must be evaluated), and where the cost-to-go is 0 (high SOC near the end of a cycle)
many controls total exactly 0: the ties' bound
(:func:`~hevopt.dp.hev._kernels.inertia_floor.tie_loses`) skips a group whose key,
formed from its least fuel, loses to both incumbents part by part, where its landing
values are ``>= 0`` in floating point
(:func:`~hevopt.dp.hev._kernels.inertia.nonnegative_window`). Just below that, where
the cost-to-go falls by many decades a node, the window bound (the least node) and the
member bound (a tangent) are far under the totals, which differ by less than their
absolute margins: :func:`~hevopt.dp.hev._kernels.inertia.falling_floor` bounds a group
whose window meets only nonincreasing nodes by the interior rule at the window's top,
less a few units of the first node. A landing next to a line or an infinite node takes
the slot's general rule inside the pass
(:func:`hevopt.dp.engine._kernels.lines.general_one_slot_into`, ``boundary_line_1d``
compiled), after the node's other candidates. ``tests/test_dp_inertia.py``,
``tests/test_inertia_member_floor.py``, ``tests/test_inertia_shared.py`` and
``tests/test_inertia_ties.py`` check each bound against the rule it bounds at landings
chosen to break it, the general rule against ``boundary_line_1d`` bit for bit, and the
solves against the three passes bit for bit.

The functions here pack the kernels' arguments (contiguous arrays of one dtype,
the battery's scalar parameters), split the member floors over the worker
threads and form the general rule's per-slot lines as ``boundary_line_1d``
forms them; they read the kernels from
:mod:`hevopt.dp.hev._kernels.inertia` at call time, so that a call takes the
compiled ones.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.hev._kernels import inertia as compiled


def plain_arguments(battery, x, tables, dt_s):
    """The kernels' ``(params, x, tables, numbers)`` from the callers' arguments."""
    power, fuel, engine, feasible, ratio_index = tables
    numbers = np.array(
        [dt_s, battery.capacity_Ah, battery.current_max_A, battery.current_min_A], float
    )
    plain = (
        np.ascontiguousarray(power, dtype=float),
        np.ascontiguousarray(fuel, dtype=float),
        np.ascontiguousarray(engine, dtype=np.intp),
        np.ascontiguousarray(feasible, dtype=np.bool_),
        np.ascontiguousarray(ratio_index, dtype=np.intp),
    )
    return battery.scalar_parameters(), np.ascontiguousarray(x, dtype=float), plain, numbers


def member_floors(battery, x, tables, dt_s, line, pool=None, threads=1):
    """``(minima, kappa, offset, falls)``: the bounds' data of a stage, shared by every
    previous ratio.

    :func:`~hevopt.dp.hev._kernels.inertia_floor.range_minima` and
    :func:`~hevopt.dp.hev._kernels.inertia.falling_runs` of the next map's values and
    the compiled member floors of
    the stage's rows ``tables`` (all previous ratios) at the nodes ``x``; the
    arguments as :func:`previous_ratio_minimum`'s. With ``pool`` (an executor of
    ``threads`` workers) the next rows go in interleaved parts, each row's
    numbers its own (the tangent search of a row starts from its last node's).
    """
    compiled._compiled()
    params, x, plain, numbers = plain_arguments(battery, x, tables, dt_s)
    minima = compiled.range_minima(line[0])
    rows = line[0].size // line[1]
    workers = threads if pool is not None else 1
    parts = [np.arange(i, rows, workers) for i in range(min(workers, rows))]

    def run(part):
        return compiled._member_floors(params, x, plain, numbers, line, minima, part)

    falls = compiled.falling_runs(line[0], line[1])
    if len(parts) == 1:
        return (minima, *run(parts[0]), falls)
    out = list(pool.map(run, parts))
    kappa, offset = out[0]
    for part, (k, o) in zip(parts[1:], out[1:], strict=True):
        kappa[part], offset[part] = k[part], o[part]
    return minima, kappa, offset, falls


def previous_ratio_minimum(battery, x, rows, tables, factors, dt_s, line, slot_lines, *, shared):
    """The compiled Bellman minimum over previous ratios: ``(value, policy, counts...)``.

    The counts: blocks skipped, landings evaluated, controls the member bound
    skipped, landings the general rule took, and blocks the ties' bound skipped
    (whole groups).

    ``tables = (power_W, fuel_g, engine_on, feasible, ratio_index)`` of shape
    ``(R, C)`` (all previous ratios; ``rows`` those to minimise over),
    ``factors = (event, ratio)``, ``line`` the next map's ``kernel_arguments()``
    and ``slot_lines`` its ``(grid, lower, upper, value_lower, value_upper)`` per
    slot (lines NaN for an empty slot); ``shared = (floors, groups)`` what every
    part of ``rows`` reads: :func:`member_floors` and
    :func:`hevopt.dp.hev._kernels.inertia_lines.slot_members` of ``tables``.
    """
    compiled._compiled()
    params, x, plain, numbers = plain_arguments(battery, x, tables, dt_s)
    event, ratio = factors
    return compiled._previous_ratio_minimum(
        params,
        x,
        np.asarray(rows, dtype=np.intp),
        plain,
        (np.ascontiguousarray(ratio, dtype=float), np.ascontiguousarray(event, dtype=float)),
        numbers,
        line,
        (slot_rules(*slot_lines), *shared),
    )


def slot_rules(grid, lower, upper, value_lower, value_upper):
    """The per-slot lines of the general rule (as ``boundary_line_1d`` forms them)."""
    grid = np.ascontiguousarray(grid, dtype=float)
    lower, upper, value_lower, value_upper = (
        np.ascontiguousarray(a, dtype=float) for a in (lower, upper, value_lower, value_upper)
    )
    with np.errstate(invalid="ignore"):
        below = np.where(np.isfinite(lower), lower, -np.inf)
        above = np.where(np.isfinite(upper), upper, np.inf)
    last_at_or_below = np.searchsorted(grid, below, side="right") - 1
    first_at_or_above = np.searchsorted(grid, above, side="left")
    return (
        grid,
        lower,
        upper,
        value_lower,
        value_upper,
        last_at_or_below.astype(np.intp),
        first_at_or_above.astype(np.intp),
    )
