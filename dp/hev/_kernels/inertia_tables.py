# SPDX-License-Identifier: MIT
"""The per-stage tables of the inertia minimum's bounds, shared by every previous ratio.

:func:`member_floors` gives, for a stage's rows (all previous ratios) and the
next map, what :func:`hevopt.dp.hev._kernels.inertia.previous_ratio_minimum`
reads in each of its parts: the next map's range minima (the window bound),
its monotone runs of nodes (the blocks whose landing values order by power),
and per (node, next row) the member bound ``fuel + kappa P + offset``
(:mod:`hevopt.dp.hev._kernels.inertia_floor`).
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.hev._kernels.inertia_floor import (
    FLOOR_INLINE,
    landing_cell,
    landing_window,
    lower_hulls,
    map_line,
    monotone_runs,
    range_minima,
    tangent_floor,
    window_floor,
)
from hevopt.dp.jit import KernelRegistry
from hevopt.model.components import battery_ocv_scalar_V, battery_resistance_scalar_ohm

HELPERS = ("battery_ocv_scalar_V", "battery_resistance_scalar_ohm", "monotone_runs",
           "landing_cell", "landing_window", "lower_hulls", "map_line", "range_minima",
           "tangent_floor", "window_floor")  # fmt: skip

_REGISTRY = KernelRegistry(
    globals(), HELPERS, inline=tuple(h for h in FLOOR_INLINE if h in HELPERS)
)
_kernel = _REGISTRY.kernel
_compiled = _REGISTRY.compile

__all__ = [
    "battery_ocv_scalar_V",
    "battery_resistance_scalar_ohm",
    "monotone_runs",
    "landing_cell",
    "landing_window",
    "lower_hulls",
    "map_line",
    "member_floors",
    "plain_arguments",
    "range_minima",
    "slot_rules",
    "tangent_floor",
    "window_floor",
]


@_kernel
def _floor_setup(tables, line):
    """``(used, p_low, p_high, hull)``: what every run of nodes of :func:`_floors_at` reads.

    ``used[row]``: some control moves to that next row; the stage's feasible
    power range; :func:`lower_hulls` of the next map.
    """
    power, fuel, engine, feasible, ratio_index = tables
    values, n, origin, inv_step, lower, upper, tol, first_in, last_in = line
    p_low, p_high = np.inf, -np.inf
    rows = values.size // n
    n_ratio = power.shape[0]
    used = np.zeros(rows, dtype=np.bool_)
    for r in range(n_ratio):
        for c in range(power.shape[1]):
            if feasible[r, c]:
                p_low, p_high = min(p_low, power[r, c]), max(p_high, power[r, c])
                used[engine[r, c] * n_ratio + ratio_index[c] if rows > 1 else 0] = True
    return used, p_low, p_high, lower_hulls(values, n, first_in, last_in)


@_kernel
def _floors_at(params, x, setup, numbers, line, minima):
    """``(kappa, offset)[node, row]`` of every next row at the nodes ``x`` (``setup`` of
    :func:`_floor_setup`).

    One bound per (node, row), shared by every previous ratio: the current's
    tangent at the middle of the stage's feasible powers under the line of
    :func:`map_line` (the hull's slope at that power's landing, under the nodes
    of the landing window).
    NaN (no bound) where an accepted landing of the stage's power range from
    that node may leave the interior cells (the bound covers interior landings
    only). A landing beyond a line by more than its tolerance is refused, so the
    window stops there: with the lines at the grid's ends, it reaches the
    tolerance past the end nodes, where the interior rule extrapolates the end
    cell, and the bound is lowered by twice what that can lose.
    """
    used, p_low, p_high, hull = setup
    dt, capacity, limits = numbers[0], numbers[1], (numbers[2], numbers[3])
    values, n, origin, inv_step, lower, upper, tol, first_in, last_in = line
    cells = (n, origin, inv_step, first_in, last_in)
    rows = values.size // n
    kappa = np.full((x.size, rows), np.nan)
    offset = np.zeros((x.size, rows))
    if not p_low <= p_high:
        return kappa, offset
    reference = 0.5 * (p_low + p_high)
    at = np.zeros(rows, dtype=np.intp)
    cap = dt / (3600.0 * capacity)
    grid_high = origin + (n - 1) / inv_step
    for node in range(x.size):
        s = x[node]
        v = battery_ocv_scalar_V(params, s)
        res = battery_resistance_scalar_ohm(params, s)
        y_lo, y_hi = landing_window((s, v, res, cap, limits), p_low, p_high)
        # a landing beyond a line's tolerance is refused: no bound needs to cover it
        y_lo, y_hi = max(y_lo, lower - tol), min(y_hi, upper + tol)
        if not (y_lo <= y_hi and y_lo >= origin - tol and y_hi <= grid_high + tol):
            continue
        j_low, j_high = (
            landing_cell(y_lo, n, origin, inv_step),
            landing_cell(y_hi, n, origin, inv_step),
        )
        position, battery = (s - origin) * inv_step, (v, res, cap * inv_step)
        for row in range(rows):
            if not used[row] or window_floor(minima, row * n, cells, y_lo, y_hi) == -np.inf:
                continue
            window = (values, row * n, j_low, j_high)
            line_at = map_line(hull, row, at[row], position, battery, reference, window)
            at[row] = line_at[3]
            kappa[node, row], offset[node, row] = tangent_floor(
                line_at, position, battery, reference
            )
            # within the tolerance past an end node the interior rule extrapolates
            # its cell, by at most tol / step of the cell's difference, and the line
            # rises by as much of its slope: twice both off the bound
            past = 0.0
            if y_lo < origin:
                past += abs(values[row * n + 1] - values[row * n]) + abs(line_at[0])
            if y_hi > grid_high:
                past += abs(values[row * n + n - 1] - values[row * n + n - 2]) + abs(line_at[0])
            offset[node, row] -= 2.0 * tol * inv_step * past
    return kappa, offset


def plain_arguments(battery, x, tables, dt_s):
    """The kernels' ``(params, x, tables, numbers)`` from the wrappers' arguments."""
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


def member_floors(battery, x, tables, dt_s, line, pool=None):
    """``(minima, kappa, offset, monotone)``: the bounds' data of a stage, shared by every
    previous ratio.

    :func:`range_minima` and :func:`monotone_runs` of the next map's values, and
    :func:`_floors_at` of the stage's rows ``tables`` (all previous ratios) at the
    nodes ``x``; the arguments as
    :func:`hevopt.dp.hev._kernels.inertia.previous_ratio_minimum`'s. With ``pool = (executor,
    threads)`` the nodes are split into that many runs, one a thread (each run
    starts its tangents' search afresh: other tangents where a landing sits on a
    hull vertex, as valid).
    """
    _compiled()
    params, x, plain, numbers = plain_arguments(battery, x, tables, dt_s)
    minima = range_minima(line[0], line[1], line[6] * line[3])  # tolerance in cells
    monotone = monotone_runs(line[0], line[1])
    setup = _floor_setup(plain, line)
    if pool is None or pool[1] < 2 or x.size < 2 * pool[1]:
        kappa, offset = _floors_at(params, x, setup, numbers, line, minima)
        return minima, kappa, offset, monotone
    executor, threads = pool
    runs = np.array_split(np.arange(x.size), threads)

    def run(nodes):
        return _floors_at(params, x[nodes], setup, numbers, line, minima)

    out = list(executor.map(run, runs))
    kappa, offset = (np.concatenate([o[i] for o in out]) for i in range(2))
    return minima, kappa, offset, monotone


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
