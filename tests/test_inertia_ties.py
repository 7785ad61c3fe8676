# SPDX-License-Identifier: MIT
"""The ties' and the falling bound of the inertia DP's compiled pass (``dp/hev/_kernels``).

Where the cost-to-go is 0 (high SOC near the end of a cycle) many controls total
exactly 0 and the strict cost bounds must keep every one of them; the ties'
bound skips a group whose least fuel's key already loses to both incumbents.
Its two claims, each at inputs chosen to break it: ``nonnegative_window`` true
only where every accepted interior landing value is ``>= 0`` in floating point
(rows that fall by hundreds of decades between neighbouring nodes, a negative
node, landings past the last node where the interpolation extrapolates below
0), and ``tie_loses`` true only where ``offer`` keeps both incumbents against
every candidate at or above the bound (keys built from a few values, so that
every part of the key ties). Just below, where the cost-to-go falls by many
decades a node, ``falling_floor`` must stay under every member's total at rows
that fall, stay flat, rise and hold an infinite node, and be tight somewhere;
its floating-point lemma is checked where ``vb - va`` cancels. The solves
against the reference path bit for bit
are ``tests/test_dp_inertia.py::test_compiled_pass_reproduces_the_reference_path_bit_for_bit``.
"""

from __future__ import annotations

import numpy as np

from hevopt.dp.hev._kernels import inertia as kernel
from hevopt.dp.hev._kernels.inertia_floor import offer, tie_loses
from hevopt.model import default_vehicle

BATTERY = default_vehicle().battery


def test_nonnegative_window_means_every_accepted_landing_is_nonnegative():
    """A true window never holds an accepted landing below 0 or off the interior cells."""
    rng = np.random.default_rng(7)
    params = BATTERY.scalar_parameters()
    grid = np.linspace(0.4, 0.8, 81)
    # decays to 0 by hundreds of decades a node (the cancellation of va + t (vb - va)),
    # a negative node, an infinite one, and a last node of 0 under a positive one
    row = np.concatenate([rng.uniform(0.0, 30.0, 40), 10.0 ** -np.arange(0, 410, 10.0)])
    row = row[: grid.size]
    row[20] = -1e-30
    row[30] = np.inf
    row[-8:-1] = rng.uniform(0.0, 1e-3, 7)
    row[-1] = 0.0
    first_in, last_in = 1, grid.size - 1
    cells = (grid.size, grid[0], 1.0 / (grid[1] - grid[0]), first_in, last_in)
    minima = kernel.range_minima(row)
    limits = (BATTERY.current_max_A, BATTERY.current_min_A)
    dt, cap_Ah = 1.0, BATTERY.capacity_Ah
    cap = dt / (3600.0 * cap_Ah)
    scale = BATTERY.current_max_A * 250.0
    true = false = checked = 0
    for s in grid:
        v = kernel.battery_ocv_scalar_V(params, s)
        res = kernel.battery_resistance_scalar_ohm(params, s)
        for _ in range(30):
            power = rng.uniform(-1.2, 1.2) * scale + rng.uniform(-0.02, 0.02, 5) * scale
            safe = kernel.nonnegative_window(
                (minima, 0, cells), (s, v, res, cap, limits), (power.min(), power.max())
            )
            true, false = true + safe, false + (not safe)
            if not safe:
                continue
            for p in power:
                d, current, y = kernel.battery_step_scalar(s, v, res, p, dt, cap_Ah)
                if not kernel.battery_current_ok_scalar(d, v, current, *limits):
                    continue
                land, interior = kernel._line_interior(
                    y, 0, row, grid.size, grid[0], cells[2], first_in, last_in
                )
                assert interior and land >= 0.0, (s, p, y, land)
                checked += 1
    assert checked > 1000 and true > 300 and false > 100  # both answers given often


def test_nonnegative_window_refuses_a_landing_past_the_last_node():
    """Past the last node (t > 1) the rule extrapolates below 0 next to a node of 0."""
    params = BATTERY.scalar_parameters()
    grid = np.linspace(0.4, 0.8, 81)
    row = np.full(grid.size, 5.0)
    row[-1] = 0.0
    cells = (grid.size, grid[0], 1.0 / (grid[1] - grid[0]), 0, grid.size - 1)
    s = grid[-1]
    v = kernel.battery_ocv_scalar_V(params, s)
    res = kernel.battery_resistance_scalar_ohm(params, s)
    cap = 1.0 / (3600.0 * BATTERY.capacity_Ah)
    limits = (BATTERY.current_max_A, BATTERY.current_min_A)
    charging = (-2e4, -1e4)  # lands above the last node
    _, _, y = kernel.battery_step_scalar(s, v, res, charging[0], 1.0, BATTERY.capacity_Ah)
    land, _ = kernel._line_interior(y, 0, row, grid.size, grid[0], cells[2], 0, grid.size - 1)
    assert land < 0.0  # what a wrong "true" would let through
    minima = kernel.range_minima(row)
    assert not kernel.nonnegative_window((minima, 0, cells), (s, v, res, cap, limits), charging)


def test_tie_loses_never_lets_offer_replace_an_incumbent():
    """Against every candidate at or above the bound, ``offer`` keeps both incumbents.

    Totals, factors and controls from a few values (0, the least subnormal, 0.5,
    1) so that the parts of the key tie as often as they differ; the bound is
    also taken at the incumbent's own parts (a tie down to the control).
    """
    rng = np.random.default_rng(11)
    xs = np.array([0.0, 5e-324, 0.5, 1.0])
    ratio_factors = np.array([0.0, 0.25])
    losses = ties = 0
    for _ in range(4000):
        event = rng.choice([0.0, 0.5], size=(2, 2))
        best = np.empty((2, 6))
        best[:, 0], best[:, 5] = np.inf, -1.0
        for _ in range(rng.integers(1, 4)):
            offer(
                best,
                event,
                (rng.choice(xs), rng.choice(ratio_factors), rng.integers(2), rng.integers(3),
                 rng.integers(6)),
            )  # fmt: skip
        if rng.random() < 0.5:  # the bound at the first incumbent's own parts
            e = rng.integers(2)
            ec, ic, x_low = int(best[e, 1]), int(best[e, 3]), best[e, 4]
            w = best[e, 2] - x_low
            c_low = int(best[e, 5]) + rng.integers(-1, 2)
        else:
            ec, ic, x_low = rng.integers(2), rng.integers(3), rng.choice(xs)
            w, c_low = rng.choice(ratio_factors), rng.integers(6)
        if not tie_loses(best, event, (x_low, w, ec, ic, c_low)):
            continue
        losses += 1
        ties += bool(np.any(x_low + w + event[:, ec] == best[:, 0]))
        for x in xs[xs >= x_low]:
            for c in range(c_low, 6):
                trial = best.copy()
                offer(trial, event, (x, w, ec, ic, c))
                assert np.array_equal(trial, best), (best, event, x_low, w, ec, ic, c_low, x, c)
    assert losses > 500 and ties > 200


def test_falling_runs_are_the_nonincreasing_finite_runs():
    """``falls[j]``: the last node of the finite nonincreasing run from ``j`` (by brute force)."""
    rng = np.random.default_rng(5)
    n = 40
    values = np.concatenate([np.sort(rng.uniform(0, 9, n))[::-1], rng.uniform(0, 9, n)])
    values[[3, 50, 51]] = np.inf
    values[10:14] = 2.0  # a flat stretch falls too
    falls = kernel.falling_runs(values, n)
    for row in range(2):
        v = values[row * n : (row + 1) * n]
        for j in range(n):
            k = j - 1 if not np.isfinite(v[j]) else j
            while np.isfinite(v[j]) and k + 1 < n and np.isfinite(v[k + 1]) and v[k + 1] <= v[k]:
                k += 1
            assert falls[row * n + j] == k, (row, j)


def test_falling_floor_never_exceeds_a_member_total():
    """The falling bound of a block under every member's fuel plus landing, and tight.

    A row that falls by up to hundreds of decades a node (the cancellation of ``va
    + t (vb - va)``), with flat stretches, a rise and an infinite node (no bound
    there); blocks of five random powers at every node: wherever a member's step
    is accepted and lands by the interior rule, the bound is at most its fuel
    plus landing value. It must also apply often and be tight to 1e-6 relative
    somewhere, or a bound of -inf would pass vacuously.
    """
    rng = np.random.default_rng(13)
    params = BATTERY.scalar_parameters()
    grid = np.linspace(0.4, 0.8, 81)
    row = np.concatenate([np.linspace(60.0, 1.0, 40), 10.0 ** -np.cumsum(rng.uniform(0, 40, 41))])
    row[20:24] = row[20]  # flat
    row[60:63] = [1e-300, 1e-200, 1e-100]  # a rise
    row[45] = np.inf
    first_in, last_in = 1, grid.size - 1
    cells = (grid.size, grid[0], 1.0 / (grid[1] - grid[0]), first_in, last_in)
    falls = kernel.falling_runs(row, grid.size)
    limits = (BATTERY.current_max_A, BATTERY.current_min_A)
    dt, cap_Ah = 1.0, BATTERY.capacity_Ah
    cap = dt / (3600.0 * cap_Ah)
    checked = bounded = tight = 0
    for s in grid:
        v = kernel.battery_ocv_scalar_V(params, s)
        res = kernel.battery_resistance_scalar_ohm(params, s)
        for _ in range(30):
            spread = 10.0 ** rng.uniform(0, 4)  # W: blocks within one cell and across several
            power = rng.uniform(-4e4, 4e4) + rng.uniform(-1, 1, 5) * spread
            fuel = rng.choice([0.0, 1e-3, 0.5], 5)
            bound = kernel.falling_floor(
                (row, falls, 0), cells, (s, v, res, cap, limits),
                (fuel.min(), power.min(), power.max()),
            )  # fmt: skip
            bounded += np.isfinite(bound)
            for p, f in zip(power, fuel, strict=True):
                d, current, y = kernel.battery_step_scalar(s, v, res, p, dt, cap_Ah)
                if not kernel.battery_current_ok_scalar(d, v, current, *limits):
                    continue
                with np.errstate(invalid="ignore"):  # inf - inf next to the infinite node
                    land, interior = kernel._line_interior(
                        y, 0, row, grid.size, grid[0], cells[2], first_in, last_in
                    )
                if interior:
                    assert bound <= f + land, (s, p, bound, f + land)
                    checked += 1
                    tight += bool(np.isfinite(bound) and f + land - bound <= 1e-6 * (f + land))
    assert checked > 2000 and bounded > 300 and tight > 50


def test_interpolation_in_a_falling_cell_stays_above_the_next_node_less_two_units():
    """The falling bound's lemma: ``fl(va + fl(t fl(vb - va))) >= vb - 2.01 u va`` for
    ``0 <= vb <= va``, ``0 <= t < 1``, ``u = 2**-53`` (the error analysis allows a dip
    below ``vb``; the bound's margin is 4.5 u), at ``t`` up to one unit under 1 and
    ``vb`` from ``va`` down to 30 decades under it, where ``vb - va`` cancels."""
    rng = np.random.default_rng(17)
    u = 2.0**-53
    va = 10.0 ** rng.uniform(-300, 3, 400_000)
    vb = va * 10.0 ** -rng.uniform(0, 30, va.size)
    t = np.nextafter(1.0, 0.0) - rng.integers(0, 2**20, va.size) * u
    t[::2] = rng.uniform(0.0, 1.0, va.size // 2)
    value = va + t * (vb - va)
    assert np.all(value >= vb - 2.01 * u * va)
