# SPDX-License-Identifier: MIT
"""The per-control bound of the inertia's compiled pass (``dp/hev/_kernels/inertia_floor.py``).

The compiled pass skips a group or a block of controls where ``fuel + kappa P +
offset`` (:func:`map_line` and :func:`tangent_floor`, tabled per node and next
row by ``_floors_at``) of its least fuel and power exceeds both incumbents, and
a single control where its own bound does; an optimistic bound would drop a winner and change the
optimum. These tests evaluate the landings the bound claims to be under, at
maps and powers chosen to break it: non-convex rows, a row that rises with the
SOC (no tangent of negative slope), a steep row, a hole, powers across the
whole stage range including the current limits.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.hev._kernels import inertia as kernel
from hevopt.dp.hev._kernels import inertia_tables as tables_kernel
from hevopt.dp.hev._kernels.inertia_floor import lower_hulls, window_floor
from hevopt.model import default_vehicle

BATTERY = default_vehicle().battery
GRID = np.linspace(0.4, 0.8, 81)
FIRST_IN, LAST_IN = 2, GRID.size - 3


def _rows(rng):
    """Next-map rows that try to break a tangent bound."""
    wavy = rng.uniform(10.0, 20.0, GRID.size)  # non-convex everywhere
    steep = 400.0 - 600.0 * GRID + rng.uniform(0.0, 3.0, GRID.size)
    rising = 10.0 + 50.0 * GRID  # the tangent's slope > 0: the least-vertex branch
    dip = 30.0 - 20.0 * GRID
    dip[40] -= 8.0  # a sharp dip, a vertex the hull must keep
    dip[55] = np.inf  # a hole inside the lines
    return np.stack([wavy, steep, rising, dip])


def test_lower_hulls_lie_under_every_finite_node():
    rng = np.random.default_rng(5)
    rows = _rows(rng)
    node, value, size, least = lower_hulls(rows.reshape(-1), GRID.size, FIRST_IN, LAST_IN)
    for row in range(rows.shape[0]):
        k = size[row]
        assert k >= 2
        j = np.arange(FIRST_IN, LAST_IN + 1)
        finite = np.isfinite(rows[row, j])
        for i in range(k - 1):
            slope = (value[row, i + 1] - value[row, i]) / (node[row, i + 1] - node[row, i])
            line = value[row, i] + slope * (j - node[row, i])
            assert np.all(line[finite] <= rows[row, j][finite] + 1e-12 * np.abs(line[finite]))
        # the vertices are nodes, by increasing node, and the least is the row's least
        assert np.all(np.diff(node[row, :k]) > 0)
        assert value[row, least[row]] == np.min(rows[row, j][finite])


def test_member_floor_never_exceeds_an_accepted_interior_landing():
    """``kappa P + offset <= landing`` wherever the table gives a bound (fuel cancels).

    Every (node, row) of the table, at the stage's own powers and at powers
    spread over their range and its ends (the current limits cut the range): the
    bound must not exceed the interior rule's value at any accepted landing; it
    must also be close somewhere (a bound of -inf everywhere would pass vacuously).
    """
    rng = np.random.default_rng(7)
    rows = _rows(rng)
    flat = np.ascontiguousarray(rows.reshape(-1))
    n, origin, inv_step = GRID.size, GRID[0], 1.0 / (GRID[1] - GRID[0])
    tol = 1e-12
    line = (flat, n, origin, inv_step, GRID[FIRST_IN], GRID[LAST_IN], tol, FIRST_IN, LAST_IN)
    dt = 4.0  # landings several cells apart: the tangents are tested away from their point
    numbers = np.array([dt, BATTERY.capacity_Ah, BATTERY.current_max_A, BATTERY.current_min_A])
    params = BATTERY.scalar_parameters()
    power = rng.uniform(-45e3, 60e3, (3, 50))
    power[0, :3] = (-80e3, 0.0, 90e3)  # past the current limits at every SOC
    feasible = rng.uniform(size=power.shape) < 0.9
    # controls moving to each of the four rows (row = engine * 3 + ratio node)
    ratio_index = np.arange(50) % 3
    engine = np.zeros(power.shape, np.intp)
    engine[:, ::6] = 1  # ratio node 0: row 3
    tables = (power, np.zeros_like(power), engine, feasible, ratio_index)
    x = np.concatenate([GRID, rng.uniform(0.4, 0.8, 40)])
    setup = tables_kernel._floor_setup(tables, line)
    kappa, offset = tables_kernel._floors_at(
        params, x, setup, numbers, line, tables_kernel.range_minima(flat, n, tol * inv_step)
    )
    assert np.all(kappa[np.isfinite(kappa)] >= 0)
    p_low, p_high = power[feasible].min(), power[feasible].max()
    trial = np.concatenate(
        [power[feasible], rng.uniform(p_low, p_high, 300), np.linspace(p_low, p_high, 41)]
    )
    checked, gaps, bounded = 0, [], 0
    for node, s in enumerate(x):
        v = kernel.battery_ocv_scalar_V(params, s)
        res = kernel.battery_resistance_scalar_ohm(params, s)
        for row in range(rows.shape[0]):
            if not np.isfinite(kappa[node, row]):
                continue
            bounded += 1
            for p in trial:
                d, current, y = kernel.battery_step_scalar(s, v, res, p, dt, BATTERY.capacity_Ah)
                if not kernel.battery_current_ok_scalar(d, v, current, *numbers[2:]):
                    continue
                if not (GRID[FIRST_IN] - tol <= y <= GRID[LAST_IN] + tol):
                    continue
                with np.errstate(invalid="ignore"):  # inf - inf next to the hole
                    land, interior = kernel._line_interior(
                        y, row * n, flat, n, origin, inv_step, FIRST_IN, LAST_IN
                    )
                if not interior:
                    continue
                bound = kappa[node, row] * p + offset[node, row]
                assert bound <= land, (row, s, p, bound, land)
                gaps.append(land - bound)
                checked += 1
    assert bounded > 100 and checked > 20000
    assert min(gaps) < 0.05  # tight somewhere: the test exercises a real bound


def _steep_end_rows():
    """Two rows whose end cell is steep towards the outside: the least node at the
    low (high) end, the next one 1e6 g above, so that the interior rule's
    extrapolation past that end falls below every node."""
    rows = np.full((2, GRID.size), 50.0)
    rows[0, 0], rows[0, 1] = 0.0, 1e6
    rows[1, -1], rows[1, -2] = 0.0, 1e6
    return rows


def _power_landing_at(s, v, res, dt, target):
    """A power whose step from ``s`` lands within a few ulps of ``target`` (bisection)."""
    low, high = -80e3, 90e3  # the landing falls as the power rises
    for _ in range(200):
        mid = 0.5 * (low + high)
        y = kernel.battery_step_scalar(s, v, res, mid, dt, BATTERY.capacity_Ah)[2]
        low, high = (mid, high) if y > target else (low, mid)
    return high


def test_member_floor_covers_the_landings_past_the_grid_ends():
    """Lines at the grid's ends: landings up to the tolerance past an end node are accepted.

    The interior rule extrapolates the end cell there; rows whose end cell is
    steep towards the outside (the least node at the end, the next one 1e6 g
    above) make that extrapolation fall below every node. Powers are placed by
    bisection to land just past each end, from nodes at and near the ends, and
    the bound must stay under every such landing and exist there (the windows
    reach past the grid by the tolerance).
    """
    rng = np.random.default_rng(11)
    n = GRID.size
    rows = np.concatenate([_steep_end_rows(), [400.0 - 600.0 * GRID, 10.0 + 50.0 * GRID]])
    flat = np.ascontiguousarray(rows.reshape(-1))
    origin, inv_step, tol = GRID[0], 1.0 / (GRID[1] - GRID[0]), 1e-12
    line = (flat, n, origin, inv_step, GRID[0], GRID[-1], tol, 0, n - 1)
    dt = 1.0
    numbers = np.array([dt, BATTERY.capacity_Ah, BATTERY.current_max_A, BATTERY.current_min_A])
    params = BATTERY.scalar_parameters()
    power = rng.uniform(-30e3, 30e3, (3, 50))
    power[0, :2] = (-80e3, 90e3)  # past the current limits at every SOC
    engine = np.zeros(power.shape, np.intp)
    engine[:, ::6] = 1
    tables = (power, np.zeros_like(power), engine, np.ones(power.shape, bool), np.arange(50) % 3)
    x = np.concatenate([GRID[:3], GRID[-3:], GRID[0] + rng.uniform(0.0, 0.01, 8)])
    x = np.concatenate([x, GRID[-1] - rng.uniform(0.0, 0.01, 8)])
    setup = tables_kernel._floor_setup(tables, line)
    kappa, offset = tables_kernel._floors_at(
        params, x, setup, numbers, line, tables_kernel.range_minima(flat, n, tol * inv_step)
    )
    past, bounded_at_ends = 0, 0
    for node, s in enumerate(x):
        v = kernel.battery_ocv_scalar_V(params, s)
        res = kernel.battery_resistance_scalar_ohm(params, s)
        targets = [origin - f * tol for f in (0.05, 0.5, 0.95)]
        targets += [GRID[-1] + f * tol for f in (0.05, 0.5, 0.95)] + [origin, GRID[-1]]
        trial = [_power_landing_at(s, v, res, dt, t) for t in targets]
        trial += list(rng.uniform(-30e3, 30e3, 40))
        for row in range(rows.shape[0]):
            if not np.isfinite(kappa[node, row]):
                continue
            bounded_at_ends += s in (GRID[0], GRID[-1])
            for p in trial:
                d, current, y = kernel.battery_step_scalar(s, v, res, p, dt, BATTERY.capacity_Ah)
                if not kernel.battery_current_ok_scalar(d, v, current, *numbers[2:]):
                    continue
                if not (GRID[0] - tol <= y <= GRID[-1] + tol):
                    continue
                land, interior = kernel._line_interior(
                    y, row * n, flat, n, origin, inv_step, 0, n - 1
                )
                assert interior
                past += not (GRID[0] <= y <= GRID[-1])
                bound = kappa[node, row] * p + offset[node, row]
                assert bound <= land, (row, s, p, y, bound, land)
    assert bounded_at_ends >= 8  # the end nodes have bounds (they reach past the grid)
    assert past > 50  # and landings past both ends were checked against them
    # the minimum's own tables: its window bound reads end nodes lowered for the tolerance
    minima = tables_kernel.member_floors(BATTERY, x, tables, dt, line)[0]
    assert np.array_equal(minima, tables_kernel.range_minima(flat, n, tol * inv_step))
    assert minima[0, 0] < tables_kernel.range_minima(flat, n, 0.0)[0, 0]


def test_window_floor_covers_the_landings_past_the_grid_ends():
    """The window bound (``block_floor``'s) under every landing its window holds, past the ends too.

    The same steep end cells: a landing up to the tolerance past an end node is
    accepted and extrapolated below every node; windows that start or stop at
    that landing (the tightest that hold it) and wider ones. The range minima
    built without the tolerance (reach 0) fail it.
    """
    n = GRID.size
    flat = np.ascontiguousarray(_steep_end_rows().reshape(-1))
    origin, inv_step, tol = GRID[0], 1.0 / (GRID[1] - GRID[0]), 1e-12
    minima = tables_kernel.range_minima(flat, n, tol * inv_step)
    cells = (n, origin, inv_step, 0, n - 1)
    checked = 0
    for row in range(2):
        for f in (0.01, 0.5, 0.99):
            for y in (origin - f * tol, GRID[-1] + f * tol, GRID[1], GRID[-2]):
                land, interior = kernel._line_interior(
                    y, row * n, flat, n, origin, inv_step, 0, n - 1
                )
                assert interior
                for below, above in ((0.0, 0.0), (0.0, 0.02), (0.02, 0.0), (tol, tol)):
                    bound = window_floor(minima, row * n, cells, y - below, y + above)
                    assert bound <= land, (row, y, below, above, bound, land)
                    checked += 1
    assert checked == 96
